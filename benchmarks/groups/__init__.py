"""The bench's groups of rows, one module each (``--only`` names them: ``benchmarks.plans.GROUPS``), and the
floor rows, which every run ends with (``floors``)."""
