"""Test machinery shipped with gshoi (no test framework needed): :mod:`gshoi.testing.fuzz` fuzzes
the file loaders, :mod:`gshoi.testing.fuzz_targets` holds the core loaders' targets and seeds.
"""
