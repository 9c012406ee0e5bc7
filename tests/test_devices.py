"""``experiment.devices``: the repetition axis sharded over devices gives the results of one device.

Two CPU devices come from ``XLA_FLAGS=--xla_force_host_platform_device_count=2``, which must be set before JAX
starts, so the multi-device runs happen in a subprocess.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import pytest

from jaxal import config
from jaxal.cli import EXIT_BAD_CONFIG
from jaxal.engine import devices
from tests.conftest import REPO, run_cli, tiny_grid_dict

# n_reps = 3 on 2 devices also exercises the padding (a copy of the last key, dropped afterwards). The CLI test below
# runs the same batch, so the persistent compilation cache the script fills spares it the compile.
SHARDED = {"experiment.n_reps": 3, "experiment.methods": ["Proposed", "Random"], "domain.goals": [[4, 4, 1]]}
SCRIPT = r"""
import json
import jax
import numpy as np
from jaxal import config
from jaxal.cli import enable_compilation_cache
from jaxal.domains import grid3d2d
from jaxal.engine.batch import run_batch
from jaxal.engine.devices import device_count
from tests.conftest import tiny_grid_dict
from tests.test_devices import SHARDED

enable_compilation_cache()  # later runs of this test skip the two compiles
assert jax.device_count() == 2, jax.devices()
out, results = {}, {}
for n in ("1", "2"):
    cfg = tiny_grid_dict(**SHARDED, **{"experiment.devices": n})
    s = config.load(cfg)
    res = run_batch(grid3d2d.build(s), s, config.hypers(s))
    results[n] = res
    out[n] = {"n_devices": res.n_devices, "sharding": res.sharding, "shape": list(res.batch_shape)}
ref, res = results["1"], results["2"]
same = {k: bool(np.array_equal(ref.metrics[k], res.metrics[k], equal_nan=True)) for k in ref.metrics}
same["theta"] = bool(np.array_equal(ref.theta, res.theta))
same.update({f"fit_{k}": bool(np.array_equal(ref.fit[k], res.fit[k])) for k in ref.fit})
out["identical"] = same
out["max_abs_theta_diff"] = float(np.max(np.abs(ref.theta - res.theta)))
out["auto"] = device_count(config.load(tiny_grid_dict(**{"experiment.devices": "auto"})))
print("RESULT " + json.dumps(out))
"""


def _two_device_env() -> dict:
    return dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS="--xla_force_host_platform_device_count=2",
                PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))


def test_devices__two_devices_give_the_results_of_one():
    # On this 2-core machine the two CPU shards run in turn (sharding "serial", jaxlib 0.10.2's LAPACK deadlock).
    proc = subprocess.run([sys.executable, "-c", SCRIPT], cwd=REPO, env=_two_device_env(), capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))
    out = json.loads(line[len("RESULT "):])
    assert out["1"]["n_devices"] == 1 and out["1"]["sharding"] == "none"
    assert out["2"]["n_devices"] == 2 and out["2"]["sharding"] in ("serial", "concurrent")
    assert out["auto"] == 2
    assert out["2"]["shape"] == out["1"]["shape"] == [1, 2, 1, 3]
    different = [k for k, same in out["identical"].items() if not same]
    assert not different, (different, out["max_abs_theta_diff"])


def test_devices__cpu_shards_run_in_turn_where_cores_are_too_few(monkeypatch):
    monkeypatch.setattr(devices, "usable_cores", lambda: 2)
    monkeypatch.delenv("JAXAL_CPU_SHARDING", raising=False)
    assert devices.sharding_mode(1) == "none"
    if jax.devices()[0].platform == "cpu":
        assert devices.sharding_mode(2) == "serial"
        monkeypatch.setattr(devices, "usable_cores", lambda: 16)
        assert devices.sharding_mode(2) == "concurrent"
        monkeypatch.setenv("JAXAL_CPU_SHARDING", "serial")
        assert devices.sharding_mode(2) == "serial"


def test_devices__more_than_available_is_a_config_error():
    s = config.load(tiny_grid_dict(**{"experiment.devices": "64"}))
    with pytest.raises(config.ConfigError, match="experiment.devices"):
        devices.device_count(s)
    assert devices.device_count(config.load(tiny_grid_dict(**{"experiment.devices": "auto"}))) >= 1


def test_devices__cli_rejects_more_devices_than_available_before_any_work(tmp_path, tiny_grid):
    cmd = [sys.executable, "-m", "jaxal", *tiny_grid, "experiment.devices=3", f"hydra.run.dir={tmp_path / 'run'}"]
    proc = subprocess.run(cmd, cwd=REPO, env=_two_device_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == EXIT_BAD_CONFIG, proc.stderr[-2000:]
    err = proc.stderr.strip().splitlines()[-1]
    assert "experiment.devices" in err and "2 available cpu" in err, err
    assert not (tmp_path / "run" / "results.json").exists()


def test_devices__cli_splits_a_cpu_into_the_requested_devices(tmp_path, tiny_grid):
    # Without XLA_FLAGS: experiment.devices=2 asks JAX for two CPU devices itself (jax_num_cpu_devices).
    sharded = [f"{k}={json.dumps(v).replace(' ', '')}" for k, v in SHARDED.items()]
    proc = run_cli([*tiny_grid, "experiment.devices=2", *sharded], tmp_path / "run", timeout=240)
    assert proc.returncode == 0, proc.stderr[-2000:]
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    assert results["environment"]["n_devices"] == 2
    assert results["batch_shape"][-1] == 3
