"""Evaluation: the paper's metrics (penetration, MPJPE, contact, image), dataset evaluation with
report tables, and the bundled demo that shows them on one sequence."""
