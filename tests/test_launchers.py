"""Hydra launcher configs (configs/hydra/launcher/): joblib and submitit's local executor for real, SLURM and Ray
composed.

A test whose launcher plugin is not installed is skipped: the plugins come with the ``cluster`` extra
(hydra-joblib-launcher and hydra-submitit-launcher are also in ``test``, so CI runs both real sweeps); Ray's is
installed by hand.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from jaxal import cli
from tests.conftest import REPO, STATUS_PROBE, TINY_GRID

CONFIG_DIR = os.path.join(REPO, "configs")
LAUNCHERS = {
    "local_joblib": ("hydra_plugins.hydra_joblib_launcher", "JoblibLauncher"),
    "local_submitit": ("hydra_plugins.hydra_submitit_launcher", "LocalLauncher"),
    "slurm": ("hydra_plugins.hydra_submitit_launcher", "SlurmLauncher"),
    "ray_cluster": ("hydra_plugins.hydra_ray_launcher", "RayLauncher"),
}


def _need(module: str) -> None:
    try:
        found = importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        found = False
    if not found:
        pytest.skip(f"{module} is not installed (the `cluster` extra)")


def _launcher(name: str, *overrides: str):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"hydra/launcher={name}", *overrides],
                      return_hydra_config=True)
    return cfg.hydra.launcher


@pytest.mark.parametrize("name", sorted(LAUNCHERS))
def test_launchers__config_composes_and_plugin_imports(name):
    module, cls = LAUNCHERS[name]
    _need(module)
    launcher = _launcher(name)
    assert launcher._target_.endswith(cls), launcher._target_
    target_module, target_cls = launcher._target_.rsplit(".", 1)
    assert hasattr(importlib.import_module(target_module), target_cls)


def test_launchers__slurm_settings_a_user_sets():
    _need("hydra_plugins.hydra_submitit_launcher")
    launcher = _launcher("slurm", "hydra.launcher.partition=gpu", "hydra.launcher.gpus_per_node=1",
                         "hydra.launcher.mem_gb=32", "hydra.launcher.timeout_min=120")
    assert (launcher.partition, launcher.gpus_per_node, launcher.mem_gb, launcher.timeout_min) == ("gpu", 1, 32, 120)
    # The batch script puts the persistent compilation cache where every job of the array finds it.
    setup = OmegaConf.to_container(launcher, resolve=True)["setup"]
    assert any(line.startswith("export JAXAL_CACHE_DIR=") for line in setup), setup


def test_launchers__joblib_runs_a_two_job_sweep_in_processes_sharing_the_compilation_cache(tmp_path):
    _need("hydra_plugins.hydra_joblib_launcher")
    sweep_dir, cache = tmp_path / "sweep", tmp_path / "cache"
    cmd = [sys.executable, "-m", "jaxal", "-m", "hydra/launcher=local_joblib", "hydra.launcher.n_jobs=2",
           *TINY_GRID, "experiment.methods=[Proposed]", "domain.goals=[[3,3,3]]", "experiment.seed=0,1",
           f"hydra.sweep.dir={sweep_dir}"]
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAXAL_CACHE_DIR=str(cache))
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Joblib.Parallel" in proc.stdout + proc.stderr  # Hydra's joblib launcher ran the jobs
    seeds = {}
    for job in ("0", "1"):
        results = json.loads((sweep_dir / job / "results.json").read_text())
        seeds[job] = results["settings"]["experiment"]["seed"]
        assert results["batch_shape"] == [1, 1, 1, 2]
    assert seeds == {"0": 0, "1": 1}
    assert (sweep_dir / "multirun.yaml").exists()
    # The jobs compiled in their own processes and wrote the persistent cache given by JAXAL_CACHE_DIR.
    assert cache.is_dir() and any(cache.iterdir()), "multirun jobs did not use the compilation cache"


def test_launchers__submitit_runs_a_sweep_in_processes_sharing_the_cache_and_reports_a_failed_job(tmp_path):
    """Three jobs through submitit's local executor (what SLURM would run, each job its own process): two that
    write their results and the compilation cache given by JAXAL_CACHE_DIR, and one whose seed is out of range.
    Hydra records the bad job as FAILED (its JobReturn, seen where the job ran) and the good ones as COMPLETED; the
    multirun waits for all three and ends with exit code 1 and one line naming the bad one."""
    _need("hydra_plugins.hydra_submitit_launcher")
    sweep_dir, cache = tmp_path / "sweep", tmp_path / "cache"
    cmd = [sys.executable, "-m", "jaxal", "-m", "hydra/launcher=local_submitit", "hydra.launcher.timeout_min=5",
           *TINY_GRID, "experiment.methods=[Proposed]", "domain.goals=[[3,3,3]]", "experiment.seed=0,1,4294967296",
           STATUS_PROBE, f"hydra.sweep.dir={sweep_dir}"]
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAXAL_CACHE_DIR=str(cache), HYDRA_FULL_ERROR="0",
               PYTHONPATH=os.pathsep.join(p for p in (REPO, os.environ.get("PYTHONPATH")) if p))
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == cli.EXIT_JOBS_FAILED, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    assert lines[0].startswith("jaxal: error: 1 job(s) of the multirun failed (each one's error.txt says why): #2 (")
    assert " experiment.seed=4294967296)" in lines[0] and "): invalid config: experiment.seed=4294967296: " in lines[0]
    assert (sweep_dir / ".submitit").is_dir() and any((sweep_dir / ".submitit").iterdir())  # submitit ran them
    seeds = {}
    for job in ("0", "1"):
        results = json.loads((sweep_dir / job / "results.json").read_text())
        seeds[job] = results["settings"]["experiment"]["seed"]
        assert results["batch_shape"] == [1, 1, 1, 2]
        assert (sweep_dir / job / "job_status.txt").read_text() == "COMPLETED\n"
    assert seeds == {"0": 0, "1": 1}
    assert (sweep_dir / "2" / "job_status.txt").read_text() == "FAILED\n"
    assert (sweep_dir / "2" / cli.ERROR_FILE).read_text().startswith("invalid config: experiment.seed=4294967296")
    assert not (sweep_dir / "2" / "results.json").exists()
    # Both good jobs' processes compiled and wrote the persistent cache at JAXAL_CACHE_DIR.
    assert cache.is_dir() and any(cache.iterdir()), "the submitit jobs did not use the compilation cache"
