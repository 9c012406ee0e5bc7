"""Independent float64 NumPy oracles for jaxal's kernels (docs/design.md 2, "tests/reference/").

Written from docs/design.md and the paper alone, without reading or importing jaxal, so that a test comparing a JAX
kernel with one of these compares two independent readings of the same text. Plain NumPy/SciPy, float64, no
batch axes. Modules: ``lscde_ref`` (docs/design.md 3.1-3.2), ``reirl_ref`` (3.3), ``mdp_ref`` (3.4-3.5) and
``grid_ref`` (the whole grid experiment of 4.1, also the sequential baseline that ``make bench`` times).
Import the modules directly (``from tests.reference import lscde_ref``); nothing is imported here so that one
oracle does not pull in the others.
"""
