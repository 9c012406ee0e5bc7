"""An example jaxal domain plug-in (``domain=corridor``); the domain itself is in ``corridor.py``.

Kept free of imports: Hydra imports this package to read ``configs/`` (``pkg://jaxal_example_domain.configs``).
"""
