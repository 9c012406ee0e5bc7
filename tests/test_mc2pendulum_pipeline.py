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

from jaxal import config, paper, runner
from jaxal.core import dpg
from jaxal.domains import mc2pendulum as mp
from jaxal.engine.batch import run_batch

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
    proc = run_cli([*TINY, "experiment.figure_format=pdf"], tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # Progress per chunk, with the moving average of each mapping.
    assert f"DPG episodes {N_EPISODES}/{N_EPISODES}" in proc.stdout
    assert "DPG episodes 5/12" in proc.stdout and "Proposed" in proc.stdout and "LinearRegression" in proc.stdout

    with open(tmp_path / "table_mc2pendulum.csv") as fh:
        rows = list(csv.DictReader(fh))
    # jaxal's columns, then the paper's: the text's one number for Fig. 5 (Proposed swings up in all trials)
    assert list(rows[0]) == ["method", "condition", "metric", "mean", "sd", "n", *paper.CSV_COLUMNS]
    with_paper = [(r["method"], r["metric"], r["paper_mean"]) for r in rows if r["paper_table"]]
    assert with_paper == [("Proposed", "success_share", "1")]
    got = {(r["method"], r["metric"]) for r in rows}
    assert got == {(m, k) for m in ("Proposed", "Proposed (per-dim)", "LinearRegression") for k in mp.TABLE_METRICS}
    assert len(rows) == 3 * len(mp.TABLE_METRICS) and {r["condition"] for r in rows} == {"swing-up"}
    for r in rows:
        if r["metric"] != "first_below_episode":  # n counts only trials that got below the threshold
            assert int(r["n"]) == N_TRIALS
        if r["metric"] == "success_share":
            assert 0.0 <= float(r["mean"]) <= 1.0
        if r["metric"] == "mean_steps":
            assert 1.0 <= float(r["mean"]) <= 60.0
    assert (tmp_path / "table_mc2pendulum.md").read_text().startswith("**")

    res = json.loads((tmp_path / "results.json").read_text())
    assert tuple(res) == runner.RESULT_KEYS  # the schema of every domain
    extra = res["domain_results"]
    methods = ["Proposed", "Proposed (per-dim)", "LinearRegression"]
    assert res["methods"] == methods and res["conditions"] == ["swing-up"]
    assert extra["labels"] == dict(zip(methods, ["Proposed", "Proposed (per-dim)", "LinearRegression"], strict=True))
    assert res["batch_shape"] == [1, 3, 1, N_TRIALS]
    for key in ("batch_compile_s", "batch_run_s", "compile_s", "run_s", "total_s"):
        assert res["timing"][key] >= 0.0
    for key in ("dpg_compile_s", "dpg_run_s"):
        assert extra["timing"][key] >= 0.0
    timing = res["timing"]
    assert timing["compile_s"] == pytest.approx(timing["batch_compile_s"] + extra["timing"]["dpg_compile_s"])
    assert "jax" in res["environment"]
    assert res["settings"]["domain"]["dpg"]["n_episodes"] == N_EPISODES
    per_rep = res["per_repetition"]["swing-up"]
    for method in methods:
        curves = extra["learning_curves"][method]
        assert np.asarray(curves["steps"]).shape == (N_TRIALS, N_EPISODES)
        assert np.asarray(curves["moving_average"]).shape == (N_TRIALS, N_EPISODES)
        assert len(curves["moving_average_mean"]) == N_EPISODES
        assert np.asarray(curves["greedy_steps_by_chunk"]).shape == (N_TRIALS, 3)
        steps = np.asarray(curves["steps"])
        assert np.all((steps >= 1) & (steps <= 60))
        trial = per_rep[method]
        assert len(trial["mean_steps"]) == N_TRIALS
        np.testing.assert_allclose(trial["mean_steps"], steps.mean(axis=1), rtol=1e-6)
        assert len(trial["reirl_iters"]) == N_TRIALS  # the batch's metrics beside the forward-RL stage's
    assert extra["episodes_by_chunk"] == [5, 10, 12]
    assert all(extra["pairs"]["agent_reached"]) and all(extra["pairs"]["expert_reached"])
    assert extra["pairs"]["explore_policy"] == "pump"
    for method in methods:  # the success measures beside the final snapshot
        trial = per_rep[method]
        ma = np.asarray(extra["learning_curves"][method]["moving_average"])[:, -1]
        np.testing.assert_array_equal(trial["final_ma_below"], (ma < 200.0).astype(float))
        assert all(v in [k / 16 for k in range(17)] for v in trial["starts_success_share"])
    for lab in extra["labels"].values():
        assert res["summary"]["success"][lab].endswith(f"/{N_TRIALS}")
    for name in ("fig5_learning.pdf", "fig5_pairs.pdf", "fig5_reward.pdf"):  # experiment.figure_format
        assert (tmp_path / name).stat().st_size > 1000 and (tmp_path / name).read_bytes()[:4] == b"%PDF", name
    assert not list(tmp_path.glob("*.png"))
    # The final actor and critics of every (method, trial) are saved in the batch's layout (121 RBFs and a bias).
    from jaxal import load_run

    run = load_run(tmp_path)
    for name in ("dpg_actor_theta", "dpg_critic_w", "dpg_critic_v"):
        w = run.artifacts[name]
        assert w.shape == (1, 3, 1, N_TRIALS, 122) and np.all(np.isfinite(w)), name
        assert np.any(w != 0), name  # learned, not the zero start
        assert run.artifact_axes[name][:4] == ("condition", "method", "sweep", "repetition")


@pytest.mark.parametrize("arg, expected", [
    ("domain.dpg.n_episodes=0", ["domain.dpg.n_episodes=0", ">= 1"]),
    ("domain.explore_policy=foo", ["domain.explore_policy='foo'", "pump", "gaussian"]),
])
def test_cli__invalid_setting_exits_2_with_one_line(tmp_path, arg, expected):
    proc = run_cli(["domain=mc2pendulum", arg], tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    for text in expected:
        assert text in lines[0], lines[0]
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
    for domain, key in (({"explore_policy": "random"}, "domain.explore_policy"),
                        ({"explore_pump_sd": -1.0}, "domain.explore_pump_sd"),
                        ({"dpg": {"eval_starts": 0}}, "domain.dpg.eval_starts")):
        with pytest.raises(config.ConfigError) as err:
            tiny_settings(**domain)
        assert err.value.key == key
    s = tiny_settings()
    assert s.domain.dpg.n_episodes == 1000 and s.domain.pairs == "per_trial"
    assert s.domain.explore_policy == "pump" and s.domain.dpg.eval_starts == 16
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


def test_eval_start_angles__equal_arcs_clear_of_upright():
    phi = mp.eval_start_angles(16)
    np.testing.assert_allclose(np.diff(phi), 2 * np.pi / 17, rtol=1e-5)
    np.testing.assert_allclose(phi, -phi[::-1], atol=1e-6)  # symmetric about hanging
    assert np.pi - np.abs(phi).max() > mp.PendulumParams().upright_tol


def test_greedy_from_starts__hanging_start_matches_the_task_start_and_starts_differ():
    """The multi-start evaluation runs the same greedy episode as the task's own start at phi = 0."""
    params = mp.build_params()
    k = mp.n_dpg_features(params)
    static = dpg.DPGStatic(max_steps=120)
    theta = jnp.zeros(k).at[-1].set(5.0)  # mu = +u_max everywhere: never swings up from rest near hanging
    tp = mp.PendulumTaskParams(params, jnp.zeros(121)[None], jnp.zeros(1))
    carry = dpg.DPGCarry(dpg.DPGWeights(theta[None], theta[None], theta[None]), dpg.default_hyper(), tp)
    phis = jnp.array([0.0, 2.9, -0.5])
    got = mp.greedy_starts_fn(static)(carry, phis)
    ref = mp.greedy_fn(static)(carry)
    assert got.steps.shape == (1, 3)
    assert int(got.steps[0, 0]) == int(ref.steps[0]) == 120 and not bool(got.reached[0, 0])
    # From 2.9 rad, full positive torque lifts the pendulum the last 0.24 rad at once; from -0.5 rad at rest a
    # constant torque only shifts the swing's centre (to asin(2 / 5) = 0.41 rad), adding no energy.
    assert bool(got.reached[0, 1]) and int(got.steps[0, 1]) < 10
    assert not bool(got.reached[0, 2])


# ----------------------------------------------------------------------------------------------------------
# The pipeline at reduced size: LSCDE's estimated reward teaches DPG the swing-up, and worse pairs teach it worse.

PIPE_TRIALS, PIPE_EPISODES = 4, 500


def pipeline(policy: str):
    """Phase 1 (pairs, LSCDE, REIRL) and phase 2 (COPDAC-Q) for LSCDE only, reduced sizes, seed 0."""
    s = config.load({
        "domain": {"name": "mc2pendulum", "explore_policy": policy, "dpg": {"n_episodes": PIPE_EPISODES}},
        "features": {"kind": "rbf"},
        "lscde": {"standardize": True},
        "reirl": {"n_samples": 300, "n_iters": 300},
        "experiment": {"n_reps": PIPE_TRIALS, "seed": 0, "methods": ["Proposed"]},
    })
    domain = mp.build(s)
    res = run_batch(domain, s, config.hypers(s, np.float32))
    out = mp.run_dpg(domain.params, s, np.asarray(res.theta[0, :, 0]), ["Proposed"], stage=lambda _: None)
    per_trial, _ = mp.dpg_metrics(out, s)
    return {k: v[0] for k, v in per_trial.items()}


def test_pipeline__lscde_reward_learns_the_swing_up_and_gaussian_pairs_learn_worse():
    pump, gauss = pipeline("pump"), pipeline("gaussian")
    # The estimated reward (no hand-made reward anywhere) teaches every trial the swing-up.
    np.testing.assert_array_equal(pump["success_share"], 1.0)
    np.testing.assert_array_equal(pump["final_ma_below"], 1.0)
    assert np.mean(pump["starts_success_share"]) >= 0.9
    # Pairs from i.i.d. Gaussian exploration (mostly near-hanging random motion) learn measurably slower:
    # more steps per episode in every trial, and 50 more on average (the trials' sd is about 10-30 steps).
    assert np.all(gauss["mean_steps"] > pump["mean_steps"]), (gauss["mean_steps"], pump["mean_steps"])
    assert np.mean(gauss["mean_steps"]) - np.mean(pump["mean_steps"]) > 50.0
