"""The bench's process and the processes it starts: single-threaded BLAS for the NumPy references, set before NumPy
is imported (``benchmarks/__init__.py`` imports this module first), the user's own variables for the command-line
runs it times, and the checkout they run in.

The NumPy references (``reference/``) are timed with single-threaded BLAS, as ``reference.grid_ref``'s docstring
asks: the variables are set here, before NumPy is imported (jaxlib's LAPACK kernels, eigh included, call SciPy's
OpenBLAS and so run single-threaded too). jaxal's XLA code keeps its own thread pool (every core).
"""

from __future__ import annotations

import os
import sys

BLAS_VARS = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
             "NUMEXPR_NUM_THREADS")
USER_ENV = {k: os.environ.get(k) for k in BLAS_VARS}  # restored for the command-line subprocesses
NUMPY_FIRST = "numpy" in sys.modules  # then the pinning below comes too late (recorded in the machine info)
for _var in BLAS_VARS:
    os.environ.setdefault(_var, "1")

# The checkout this package lives in (benchmarks/ is not installed): git revision, cwd of the CLI subprocesses.
REPO_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def subprocess_env() -> dict[str, str]:
    """The environment of a command-line run the bench times: the user's BLAS variables (not the bench's pinning),
    on the CPU."""
    env = {k: v for k, v in os.environ.items() if k not in BLAS_VARS}
    env.update({k: v for k, v in USER_ENV.items() if v is not None})
    env["JAX_PLATFORMS"] = "cpu"
    return env
