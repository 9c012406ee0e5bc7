"""Independent float64 NumPy oracles for jaxal's kernels (docs/design.md 2, "reference/").

Written from docs/design.md and the paper alone, without reading or importing jaxal, so that a test comparing a JAX
kernel with one of these compares two independent readings of the same text. Plain NumPy/SciPy, float64, no
batch axes. Modules: ``lscde_ref`` (docs/design.md 3.1-3.2), ``reirl_ref`` (3.3), ``mdp_ref`` (3.4-3.5),
``lake_ref`` and ``pendulum_ref`` (the frozen lake's and the pendulum's metrics) and ``grid_ref`` (the whole grid
experiment of 4.1, also the sequential baseline that ``make bench`` times); ``imitation_peer.py`` is a script the
bench runs under a peer library's own Python.

A top-level package of the checkout, beside ``jaxal/`` and not shipped in its wheel: the tests and the benchmarks
both import it by name from the repository root (``from reference import lscde_ref``). Nothing is imported here so
that one oracle does not pull in the others.
"""
