"""The benchmark harness (``make bench`` = ``python -m benchmarks.bench``, docs/bench.md).

It belongs to the checkout, not to the installed package: it times jaxal against the float64 NumPy references in
``tests/reference/``, which it imports as ``tests.reference`` from the repository root.
"""
