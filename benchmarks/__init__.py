"""The benchmark harness (``make bench`` = ``python -m benchmarks.bench``, docs/bench.md).

It belongs to the checkout, not to the installed package: it times jaxal against the float64 NumPy references of
the top-level ``reference`` package, which it imports by name from the repository root. One module per role:
``plans`` (what each mode runs), ``harness`` (timing and rows), ``problems`` (the settings, domains and compiled
batches the groups time), ``cost`` (the floors' cost models), ``groups/`` (one module per group of rows),
``record`` (the machine and latest.md), ``plots`` (scaling.png) and ``cli`` (the command line; ``bench`` is its
``python -m`` entry).
"""

# First, before any module of the package imports NumPy: single-threaded BLAS for the references.
from benchmarks import process as _process  # noqa: F401
