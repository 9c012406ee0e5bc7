"""Shared test helpers: tiny configurations that compile and run in seconds on 2 CPU cores."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from hydra.experimental.callback import Callback

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def pytest_configure(config):
    """The CLI's persistent compilation cache (``JAXAL_CACHE_DIR``; ``off`` disables it) in the test process too.

    Each ``engine.batch.run_batch`` lowers and compiles its batch anew, and many tests run the same tiny batches
    (the CLI subprocesses' among them), so a repeat loads the executable instead of compiling it again. An
    optimisation only: the executable is the one XLA compiles, and results never depend on it.
    """
    from jaxal.cli import enable_compilation_cache

    enable_compilation_cache()

# A 5x5x5 -> 5x5 grid with short loops: the same code paths as the paper's settings, small shapes.
TINY_GRID = [
    "domain=grid3d2d",
    "domain.expert_shape=[5,5,5]",
    "domain.agent_shape=[5,5]",
    "domain.goals=[[3,3,3],[4,4,1]]",
    "domain.n_paired=20",
    "domain.n_demos=5",
    "domain.horizon=10",
    "lscde.n_kernels=20",
    "lscde.sigma_grid=[0.3,1.0,3.0]",
    "lscde.lambda_grid=[0.01,0.1,1.0]",
    "reirl.n_samples=100",
    "reirl.n_iters=60",
    "vi.n_sweeps=200",
    "experiment.n_reps=2",
    "experiment.figures=false",
]


def tiny_grid_dict(**overrides) -> dict:
    """The TINY_GRID settings as a plain dict for ``jaxal.config.load``."""
    cfg = {
        "domain": {"name": "grid3d2d", "expert_shape": [5, 5, 5], "agent_shape": [5, 5],
                   "goals": [[3, 3, 3], [4, 4, 1]], "n_paired": 20, "n_demos": 5, "horizon": 10},
        "lscde": {"n_kernels": 20, "sigma_grid": [0.3, 1.0, 3.0], "lambda_grid": [0.01, 0.1, 1.0]},
        "reirl": {"n_samples": 100, "n_iters": 60},
        "vi": {"n_sweeps": 200},
        "experiment": {"n_reps": 2, "figures": False},
    }
    for key, value in overrides.items():
        section, name = key.split(".", 1)
        cfg.setdefault(section, {})[name] = value
    return cfg


def run_cli(args: list[str], run_dir, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -m jaxal <args> hydra.run.dir=<run_dir>`` in a subprocess (CPU only)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", HYDRA_FULL_ERROR="0")
    cmd = [sys.executable, "-m", "jaxal", *args, f"hydra.run.dir={run_dir}"]
    return subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def tiny_grid():
    return list(TINY_GRID)


def direction_tolerance(iters_a, iters_b, direction_tol: float, window: int):
    """How far apart the reward directions theta / |theta| of two runs of the same REIRL problem may lie, per
    instance, when their float32 rounding differs (another batch layout, another CPU, another XLA option).

    REIRL amplifies one ulp into another iterate, and on an unbounded dual only the direction has a limit. The
    direction rule stops once u = theta / |theta| moved at most ``direction_tol`` over a ``window``; two runs on
    nearly the same path move about that much per window near their stops, so runs that stopped k windows apart
    lie about (k + 1) ``direction_tol`` apart. Runs stopped at the same iteration (the cap, or the gradient rule on
    a bounded dual) get one ``direction_tol``.
    """
    import numpy as np

    windows_apart = np.abs(np.asarray(iters_a, np.int64) - np.asarray(iters_b, np.int64)) / window
    return direction_tol * (np.ceil(windows_apart) + 1.0)


def assert_same_direction(theta_a, theta_b, iters_a, iters_b, direction_tol: float, window: int) -> None:
    """theta [..., K] of two runs agree in direction within ``direction_tolerance`` of each instance."""
    import numpy as np

    def unit(t):
        t = np.asarray(t, np.float64)
        norm = np.linalg.norm(t, axis=-1, keepdims=True)
        return t / np.where(norm > 0, norm, 1.0)

    gap = np.linalg.norm(unit(theta_a) - unit(theta_b), axis=-1)
    tol = direction_tolerance(iters_a, iters_b, direction_tol, window)
    bad = np.argwhere(gap > tol)
    if bad.size:
        first = tuple(bad[0])
        raise AssertionError(f"directions differ at {bad[:5].tolist()}: gap {gap[first]:.3g} > {tol[first]:.3g}")


class JobStatusProbe(Callback):
    """A Hydra callback for tests: writes each job's ``JobReturn.status`` (what Hydra recorded for the job: COMPLETED
    or FAILED) into ``<job dir>/job_status.txt``. Hydra calls ``on_job_end`` where the job ran (this process, or a
    launcher's worker), so the file is the launcher's own record. Add it with ``STATUS_PROBE``."""

    def on_job_end(self, config, job_return, **kwargs) -> None:
        path = os.path.join(config.hydra.runtime.output_dir, "job_status.txt")
        with open(path, "w") as fh:
            fh.write(job_return.status.name + "\n")


STATUS_PROBE = "+hydra.callbacks.status_probe._target_=tests.conftest.JobStatusProbe"
