"""The test suite, a regular package so that ``tests.conftest`` imports by name from the repository root (pyproject's
``pythonpath = ["."]``) and a ``tests`` package installed elsewhere cannot shadow it. The float64 NumPy oracles the
tests compare against are the top-level ``reference`` package beside it, which the benchmarks time too."""
