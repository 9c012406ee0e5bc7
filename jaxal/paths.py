"""Where jaxal's shipped files are: ``configs/`` and ``sweeps/`` inside the installed package, or in the checkout.

The repository keeps ``configs/`` and ``sweeps/`` at its top level; a wheel (``pip install .``) ships copies of them
as ``jaxal/configs`` and ``jaxal/sweeps`` (setup.py maps them), so an installed jaxal runs from any directory. A
checkout run in place or installed editable has no such copies and reads the repository's folders.
"""

from __future__ import annotations

import os

PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))
_PARENT = os.path.dirname(PACKAGE_DIR)
# The repository root when this package is a source checkout (run in place or installed editable), else None:
# only then do git revisions, docs links and the benchmark's NumPy references (reference/) exist.
CHECKOUT_DIR = (_PARENT if os.path.isfile(os.path.join(_PARENT, "pyproject.toml"))
                and os.path.isfile(os.path.join(_PARENT, "configs", "config.yaml")) else None)


def data_dir(name: str) -> str:
    """The folder ``configs`` or ``sweeps``: the installed package's copy first, else the checkout's."""
    packaged = os.path.join(PACKAGE_DIR, name)
    if os.path.isdir(packaged):
        return packaged
    if CHECKOUT_DIR is not None:
        return os.path.join(CHECKOUT_DIR, name)
    raise FileNotFoundError(f"jaxal: no {name}/ in {PACKAGE_DIR} (a broken install?) and no source checkout around it")


CONFIG_DIR = data_dir("configs")
SWEEPS_DIR = data_dir("sweeps")
