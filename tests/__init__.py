"""The test suite, a regular package so that ``tests.reference`` (the float64 NumPy oracles) and ``tests.conftest``
import by name from the repository root, for the tests (pyproject's ``pythonpath = ["."]``) and for the benchmarks
(``python -m benchmarks.bench``) alike, and a ``tests`` package installed elsewhere cannot shadow them."""
