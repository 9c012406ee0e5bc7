"""Mountain car -> pendulum end to end (sec. IV-C, Fig. 5): the CLI, its outputs, validation, DPG in chunks."""

import csv
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal import config
from jaxal.domains import mc2pendulum as mp

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# Small shapes and short loops, the same code paths as the default run.
N_TRIALS, N_EPISODES, CHUNK = 2, 12, 5
TINY = [
    "domain=mc2pendulum",
    "domain.n_demos=3",
    "domain.n_paired=30",
    "domain.explore_candidates=32",
    f"domain.dpg.n_episodes={N_EPISODES}",
    f"domain.dpg.chunk={CHUNK}",  # 12 = 5 + 5 + 2: a short last chunk
    "domain.dpg.max_steps=60",
    "domain.dpg.window=4",
    "lscde.n_kernels=30",
    "lscde.sigma_grid=[0.3,1.0]",
    "lscde.lambda_grid=[0.1,1.0]",
    "reirl.n_samples=40",
    "reirl.n_iters=10",
    f"experiment.n_reps={N_TRIALS}",
]


def run_cli(args, run_dir, timeout=300):
    env = dict(os.environ, JAX_PLATFORMS="cpu", HYDRA_FULL_ERROR="0")
    cmd = [sys.executable, "-m", "jaxal", *args, f"hydra.run.dir={run_dir}"]
    return subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)


def tiny_settings(**domain):
    return config.load({
        "domain": {"name": "mc2pendulum", "n_demos": 3, "n_paired": 30, **domain},
        "features": {"kind": "rbf"},
        "lscde": {"standardize": True},
        "experiment": {"n_reps": N_TRIALS, "methods": ["Proposed", "LinearRegression"]},
    })


def test_cli__tiny_run_writes_table_json_and_figures(tmp_path):
    proc = run_cli(TINY, tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # Progress per chunk, with the moving average of each mapping.
    assert f"DPG episodes {N_EPISODES}/{N_EPISODES}" in proc.stdout
    assert "DPG episodes 5/12" in proc.stdout and "LSCDE" in proc.stdout and "LinearRegression" in proc.stdout

    with open(tmp_path / "table_mc2pendulum.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["method", "condition", "metric", "mean", "sd", "n"]
    got = {(r["method"], r["metric"]) for r in rows}
    assert got == {(m, k) for m in ("LSCDE", "LSCDE (per-dim)", "LinearRegression") for k in mp.TABLE_METRICS}
    assert len(rows) == 9 and {r["condition"] for r in rows} == {"swing-up"}
    for r in rows:
        if r["metric"] != "first_below_episode":  # n counts only trials that got below the threshold
            assert int(r["n"]) == N_TRIALS
        if r["metric"] == "success_share":
            assert 0.0 <= float(r["mean"]) <= 1.0
        if r["metric"] == "mean_steps":
            assert 1.0 <= float(r["mean"]) <= 60.0
    assert (tmp_path / "table_mc2pendulum.md").read_text().startswith("**")

    res = json.loads((tmp_path / "results.json").read_text())
    for key in ("settings", "per_trial", "learning_curves", "timing", "environment", "lscde", "pairs", "summary"):
        assert key in res, key
    assert res["labels"] == ["LSCDE", "LSCDE (per-dim)", "LinearRegression"]
    assert res["methods"] == ["Proposed", "Proposed (per-dim)", "LinearRegression"]
    for key in ("irl_compile_s", "irl_run_s", "dpg_compile_s", "dpg_run_s", "total_s"):
        assert res["timing"][key] >= 0.0
    assert "jax" in res["environment"]
    assert res["settings"]["domain"]["dpg"]["n_episodes"] == N_EPISODES
    for lab in res["labels"]:
        curves = res["learning_curves"][lab]
        assert np.asarray(curves["steps"]).shape == (N_TRIALS, N_EPISODES)
        assert np.asarray(curves["moving_average"]).shape == (N_TRIALS, N_EPISODES)
        assert len(curves["moving_average_mean"]) == N_EPISODES
        assert np.asarray(curves["greedy_steps_by_chunk"]).shape == (N_TRIALS, 3)
        steps = np.asarray(curves["steps"])
        assert np.all((steps >= 1) & (steps <= 60))
        trial = res["per_trial"][lab]
        assert len(trial["mean_steps"]) == N_TRIALS
        np.testing.assert_allclose(trial["mean_steps"], steps.mean(axis=1), rtol=1e-6)
    assert res["episodes_by_chunk"] == [5, 10, 12]
    assert all(res["pairs"]["agent_reached"]) and all(res["pairs"]["expert_reached"])
    for name in ("fig5_learning.png", "fig5_pairs.png", "fig5_reward.png"):
        assert (tmp_path / name).stat().st_size > 1000, name


def test_cli__invalid_setting_exits_2_with_one_line(tmp_path):
    proc = run_cli(["domain=mc2pendulum", "domain.dpg.n_episodes=0"], tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "domain.dpg.n_episodes=0" in lines[0] and ">= 1" in lines[0]
    assert not (tmp_path / "results.json").exists()


def test_validate__names_key_value_and_allowed():
    with pytest.raises(config.ConfigError) as err:
        tiny_settings(dpg={"reward_norm": "minmax"})
    assert err.value.key == "domain.dpg.reward_norm" and err.value.value == "minmax"
    assert "maxabs" in err.value.allowed
    with pytest.raises(config.ConfigError) as err:
        tiny_settings(pairs="once")
    assert err.value.key == "domain.pairs"
    for section, value, key in (
        ("experiment", {"methods": ["Proposed", "Optimal"]}, "experiment.methods"),
        ("features", {"kind": "onehot"}, "features.kind"),
        ("experiment", {"sweep": {"n_paired": [10, 20]}}, "experiment.sweep.n_paired"),
    ):
        cfg = {"domain": {"name": "mc2pendulum"}, "features": {"kind": "rbf"}, "experiment": {"methods": ["Proposed"]}}
        cfg[section] = {**cfg.get(section, {}), **value}
        with pytest.raises(config.ConfigError) as err:
            config.load(cfg)
        assert err.value.key == key
    s = tiny_settings()
    assert s.domain.dpg.n_episodes == 1000 and s.domain.pairs == "per_trial"
    hash(s)  # static settings are hashable


def test_normalise_reward__maxabs_and_shifted():
    params = mp.build_params()
    theta = jnp.asarray(np.random.default_rng(0).normal(size=(3, 121)), jnp.float32)

    @jax.jit
    def rewards(theta):  # the normalised rewards on the lattice, both modes
        out = []
        for mode in mp.REWARD_NORMS:
            th, off = mp.normalise_reward(params, theta, mode)
            out.append(mp.lattice_rewards(params, th) + off[..., None])
        return out

    maxabs, shifted = (np.asarray(r) for r in rewards(theta))
    np.testing.assert_allclose(np.abs(maxabs).max(axis=1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(shifted.max(axis=1), 0.0, atol=1e-5)
    np.testing.assert_allclose(shifted.min(axis=1), -1.0, atol=1e-5)
    # A constant (zero) reward stays zero and finite.
    for r in rewards(jnp.zeros((3, 121))):
        np.testing.assert_array_equal(r, 0.0)


def test_first_below__skips_partial_windows_and_never_is_nan():
    ma = np.array([[10.0, 10.0, 5.0, 4.0, 3.0], [10.0, 9.0, 9.0, 9.0, 9.0], [1.0, 1.0, 1.0, 1.0, 1.0]])
    got = mp.first_below(ma, threshold=5.0, window=3)
    np.testing.assert_array_equal(got[[0, 2]], [4.0, 3.0])  # episode 4 (1-based); partial windows skipped
    assert np.isnan(got[1])


def test_run_dpg__chunk_size_does_not_change_the_numbers():
    base = dict(n_episodes=4, max_steps=30, window=2)
    theta = np.asarray(np.random.default_rng(1).normal(size=(2, N_TRIALS, 121)), np.float32)
    params = mp.build_params()
    outs = []
    for chunk in (4, 2):
        s = tiny_settings(dpg=dict(base, chunk=chunk))
        outs.append(mp.run_dpg(params, s, theta, ["a", "b"], stage=lambda _: None))
    np.testing.assert_array_equal(outs[0].steps, outs[1].steps)
    np.testing.assert_array_equal(outs[0].greedy_steps, outs[1].greedy_steps)
    assert outs[0].steps.shape == (2, N_TRIALS, 4)
    np.testing.assert_array_equal(outs[1].episodes_by_chunk, [2, 4])
