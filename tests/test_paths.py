"""Paths of the engine that a plain run does not take: the ``shard_map`` branch of ``experiment.devices``, and a
sweep over several goals, whose flattened rows must carry the right labels (``experiment.max_batch`` is checked in
tests/test_experiment.py, against its plain batch)."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from jaxal import config
from jaxal.domains import grid3d2d
from jaxal.engine.batch import run_batch
from jaxal.engine.devices import usable_cores
from tests.conftest import REPO, TINY_GRID, run_cli, tiny_grid_dict

METHODS = ["Proposed", "Optimal", "Random"]
# Results of the kernels (not REIRL's continuous diagnostics, which follow float32 reassociation).
RESULTS = ("policy_loss_1e-2", "policy_loss_classic", "terminal_x", "terminal_y", "terminal_share",
           "constant_reward", "argmax_stable")


SHARD_SCRIPT = r"""
import json, os
import jax, numpy as np
from jaxal import config
from jaxal.domains import grid3d2d
from jaxal.engine.batch import run_batch
from tests.conftest import tiny_grid_dict

results = {}
for devices in ("1", "2"):
    s = config.load(tiny_grid_dict(**{"experiment.n_reps": 3, "experiment.methods": ["Proposed", "Random"],
                                      "domain.goals": [[4, 4, 1]], "experiment.devices": devices}))
    results[devices] = run_batch(grid3d2d.build(s), s, config.hypers(s))
one, two = results["1"], results["2"]
print("RESULT " + json.dumps({
    "sharding": two.sharding, "n_devices": two.n_devices,
    "same": all(np.array_equal(one.metrics[k], two.metrics[k], equal_nan=True) for k in one.metrics)
    and bool(np.array_equal(one.theta, two.theta)),
}))
"""


def test_paths__shard_map_branch_runs_where_the_machine_allows():
    """Two devices through ``jax.shard_map`` (sharding "concurrent"), where the machine can run it.

    On a CPU with fewer than 3 cores the engine runs the shards in turn instead (``engine.devices.sharding_mode``:
    two CPU devices on two cores deadlock in jaxlib 0.10.2's batched LAPACK), so the branch cannot run here and
    the test says so rather than passing on the fallback.
    """
    if usable_cores() < 3:
        pytest.skip(f"shard_map on 2 CPU devices needs >= 3 cores (jaxlib's LAPACK deadlock); this machine has "
                    f"{usable_cores()}")
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS="--xla_force_host_platform_device_count=2",
               PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("JAXAL_CPU_SHARDING", None)
    proc = subprocess.run([sys.executable, "-c", SHARD_SCRIPT], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))[len("RESULT "):])
    assert out["sharding"] == "concurrent" and out["n_devices"] == 2, out
    assert out["same"], out


GOALS = [[3, 3, 3], [4, 4, 1]]
SWEEP = [10, 20]


@pytest.fixture(scope="module")
def sweep_run(tmp_path_factory):
    """A two-goal Table III sweep through the CLI, and the same batch in-process (same seed, same numbers)."""
    run_dir = tmp_path_factory.mktemp("sweep") / "run"
    args = [a for a in TINY_GRID if not a.startswith("experiment.n_reps")]
    # One REIRL iteration: theta_half is then REIRL's start, theta = 0, so argmax_stable has a known value.
    args = [a for a in args if not a.startswith("reirl.n_iters")]
    args += ["experiment=table3", "experiment.n_reps=2", f"experiment.methods=[{','.join(METHODS)}]",
             f"experiment.sweep.n_paired=[{','.join(map(str, SWEEP))}]", "reirl.n_iters=1"]
    proc = run_cli(args, run_dir)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads((run_dir / "results.json").read_text())
    s = config.load(tiny_grid_dict(**{"experiment.name": "table3", "experiment.methods": METHODS,
                                      "experiment.sweep": {"n_paired": SWEEP}, "reirl.n_iters": 1}))
    res = run_batch(grid3d2d.build(s), s, config.hypers(s))
    return results, res, run_dir


def test_paths__multi_goal_sweep_rows_carry_their_labels(sweep_run):
    results, res, run_dir = sweep_run
    labels = [f"({','.join(map(str, g))}) n_paired={n}" for g in GOALS for n in SWEEP]
    assert results["conditions"] == labels
    assert res.batch_shape == (len(GOALS), len(METHODS), len(SWEEP), 2)
    per = results["per_repetition"]
    for ci, goal in enumerate(GOALS):
        for si, n in enumerate(SWEEP):
            label = f"({','.join(map(str, goal))}) n_paired={n}"
            for mi, method in enumerate(METHODS):
                for metric in RESULTS:
                    np.testing.assert_allclose(per[label][method][metric], res.metrics[metric][ci, mi, si],
                                               rtol=1e-5, atol=1e-6, err_msg=(label, method, metric))
            # The Optimal row of a label is at that label's goal.
            np.testing.assert_array_equal(per[label]["Optimal"]["terminal_x"], goal[0])
            np.testing.assert_array_equal(per[label]["Optimal"]["terminal_y"], goal[1])
    # The sweep axis of the LSCDE fit: b = min(n_kernels, n_paired) kernels at each sweep point.
    np.testing.assert_array_equal(np.asarray(results["lscde"]["n_kernels"]), [[10, 10], [20, 20]])
    # The table's rows: one per (label, method) with that label's per-repetition mean.
    with open(run_dir / "table3.csv") as fh:
        rows = list(csv.DictReader(fh))
    seen = set()
    for row in rows:
        values = per[row["condition"]][row["method"]]["policy_loss_1e-2"]
        assert float(row["mean"]) == pytest.approx(np.mean(values), rel=1e-5, abs=1e-9), row
        assert float(row["sd"]) == pytest.approx(np.std(values, ddof=1), rel=1e-5, abs=1e-9), row
        seen.add((row["condition"], row["method"]))
    assert seen == {(lab, m) for lab in labels for m in METHODS}



def test_paths__argmax_stability_compares_with_the_half_way_iterate(sweep_run):
    """After one iteration the half-way iterate is theta = 0, whose R_hat ties every state: argmax R_hat is
    "stable" exactly where the final reward is constant too, and nowhere else."""
    _, res, _ = sweep_run
    stable, constant = res.metrics["argmax_stable"].astype(bool), res.metrics["constant_reward"].astype(bool)
    np.testing.assert_array_equal(stable, constant)
    assert not constant.all()
