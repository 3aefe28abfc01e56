"""gshoi: denoising Gaussian hand-object interaction (2DGS, J2GS, diffusion, GDP), with
physics checks and teleoperation. The design of record is docs/architecture.md."""

__version__ = "0.2.0"
