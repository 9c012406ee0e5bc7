"""The link-arms domain through the engine (paper sec. IV-B, Table IV, Fig. 4; docs/design.md 4.2).

Three parts: the Domain's functions on hand-made inputs (fast, in-process), the config rules (in-process, and
the CLI's exit code 2 with one line), and ONE small run of ``python -m jaxal domain=linkarms`` in a subprocess
whose outputs every test of the last part reads (one compile for the whole file).
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal import config, paper
from jaxal.core import mdp, reirl
from jaxal.core.pipeline import mean_features
from jaxal.domains import linkarms as L

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
METHODS = ["Proposed", "Proposed (density)", "Proposed (per-dim)", "LinearRegression", "Optimal", "Random"]
STRAIGHT_UP = [0.0, 1.0, 0.0, 2.0, 0.0, 3.0]
# Small but sufficient: with these, Optimal reaches the straight-up goal exactly in every repetition.
SMALL = ["experiment.n_reps=2", "reirl.n_iters=50", "reirl.n_samples=100", "vi.n_sweeps=400"]


def arms_settings(**overrides) -> config.Settings:
    cfg = {"domain": {"name": "linkarms"}, "reirl": {"n_samples": 64}}
    for key, value in overrides.items():
        section, name = key.split(".", 1)
        cfg.setdefault(section, {})[name] = value
    return config.load(cfg)


def run_cli(args: list[str], run_dir, timeout: float = 300) -> subprocess.CompletedProcess:
    env = dict(os.environ, JAX_PLATFORMS="cpu", HYDRA_FULL_ERROR="0")
    cmd = [sys.executable, "-m", "jaxal", "domain=linkarms", *args, f"hydra.run.dir={run_dir}"]
    return subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def arms():
    s = arms_settings()
    return s, L.build(s)


# --- the Domain's functions ---------------------------------------------------------------------------------


def test_linkarms__config_defaults(arms):
    s, dom = arms
    d = s.domain
    assert (d.name, d.n_paired, d.n_demos, d.horizon, d.eval_steps) == ("linkarms", 48, 30, 50, 100)
    assert dom.condition_labels == ("a", "b") and dom.condition_has_truth == (True, False)
    assert dom.feature_kind == "onehot" and dom.feature_map.centres.shape == (3344, 6)
    assert dom.params.agent_opt_mask.shape == (2, 3344, 27) and dom.params.expert_opt_mask.shape == (2, 240, 9)
    # condition b has no agent truth: its "optimal" agent policy is the uniform one (harmless, not reported)
    assert bool(jnp.all(dom.params.agent_opt_mask[1]))
    np.testing.assert_allclose(np.rad2deg(np.asarray(dom.params.expert_direction)), [90.0, 67.5], atol=1e-4)


def test_linkarms__expert_demos_reach_and_stay_at_the_goal(arms):
    _, dom = arms
    p = dom.params
    for c, goal in enumerate(([0, 1, 0, 2], [np.sqrt(0.5), np.sqrt(0.5), np.sqrt(0.5), 1 + np.sqrt(0.5)])):
        x = np.asarray(jax.jit(dom.expert_demos)(p, jax.random.key(c), c))
        assert x.shape == (30, 50, 4)
        np.testing.assert_allclose(x[:, -10:], np.broadcast_to(goal, (30, 10, 4)), atol=1e-6)
        assert len({tuple(r) for r in np.round(x[:, 0], 4)}) > 10  # uniform random starts


def test_linkarms__agent_demos_and_samples_follow_the_tables(arms):
    _, dom = arms
    p = dom.params
    nxt = np.asarray(p.agent.table)
    opt = np.asarray(jax.jit(dom.agent_demos, static_argnums=3)(p, jax.random.key(0), 0, "optimal"))
    assert opt.shape == (30, 50)
    np.testing.assert_array_equal(opt[:, -1], int(p.agent_goal[0]))
    samples = np.asarray(jax.jit(dom.reirl_samples)(p, jax.random.key(1)))
    assert samples.shape == (64, 50) and samples.min() >= 0 and samples.max() < 3344
    for traj in (opt, samples):
        # every step is one of the 27 moves of the state it leaves (forbidden moves stay)
        assert np.all(np.any(nxt[traj[:, :-1]] == traj[:, 1:, None], axis=-1))


def test_linkarms__visit_counts_equal_the_dense_counts(arms):
    s, dom = arms
    obs = jax.jit(dom.reirl_samples)(dom.params, jax.random.key(2))
    gamma = jnp.float32(0.98)
    F = dom.trajectory_features(dom.params, obs, gamma)
    assert isinstance(F, reirl.VisitCounts)
    dense = jax.jit(mdp.discounted_visit_counts, static_argnums=1)(obs, 3344, gamma)
    np.testing.assert_allclose(np.asarray(mean_features(F, 3344)), np.asarray(dense.mean(0)), atol=1e-6)
    np.testing.assert_allclose(np.asarray(mean_features(dense, 3344)), np.asarray(dense.mean(0)))
    theta = jax.random.normal(jax.random.key(3), (3344,))
    np.testing.assert_allclose(np.asarray(reirl.apply(F, theta)), np.asarray(dense @ theta), rtol=1e-5, atol=1e-4)


def test_linkarms__dense_counts_option():
    s = arms_settings(**{"domain.visit_counts": False})
    dom = L.build(s)
    obs = jnp.asarray(np.asarray(dom.params.pair_agent)[None, :50])
    dense = dom.trajectory_features(dom.params, obs, jnp.float32(0.5))
    assert dense.shape == (1, 3344)
    np.testing.assert_allclose(float(dense.sum()), (1 - 0.5**48) / 0.5, rtol=1e-6)
    want = np.zeros(3344)
    for t, state in enumerate(np.asarray(obs)[0]):
        want[state] += 0.5**t
    np.testing.assert_allclose(np.asarray(dense)[0], want, rtol=1e-6, atol=1e-30)


def _evaluate(dom, c, theta):
    return {k: np.asarray(v) for k, v in jax.jit(dom.evaluate)(dom.params, c, theta, theta, jnp.float32(0.98)).items()}


def test_linkarms__evaluate_hand_made_rewards(arms):
    _, dom = arms
    p = dom.params
    goal = int(p.agent_goal[0])
    out = _evaluate(dom, 0, 5.0 * jax.nn.one_hot(goal, 3344))
    np.testing.assert_array_equal([out[m] for m in L.END_METRICS], STRAIGHT_UP)  # exact, no rounding residue
    assert out["goal_reached"] == 1 and out["terminal_fixed"] and out["terminal_at_argmax"]
    assert out["direction_match"] == 1 and not out["constant_reward"] and out["argmax_stable"]
    assert out["vi_residual"] < 1e-3
    # theta = 0: a constant reward; the stay action wins ties, so the arm stays at its initial posture
    out = _evaluate(dom, 1, jnp.zeros(3344))
    assert out["constant_reward"] and np.isnan(out["goal_reached"])
    np.testing.assert_allclose([out[m] for m in L.END_METRICS], [0, -1, 0, -2, 0, -3], atol=1e-6)
    # condition b: the posture (45, 67.5, 90) deg points its tip where the expert's (45, 90) does (67.5 deg)
    target = int(np.flatnonzero((np.asarray(p.agent_states) == [2, 3, 4]).all(1))[0])
    out = _evaluate(dom, 1, jax.nn.one_hot(target, 3344))
    assert out["direction_match"] == 1 and out["direction_error_deg"] < 1e-3
    out = _evaluate(dom, 0, jax.nn.one_hot(target, 3344))  # 22.5 deg off vertical: outside half a bin
    assert out["direction_match"] == 0 and abs(out["direction_error_deg"] - 22.5) < 1e-3


# --- config rules -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "overrides, key",
    [
        ({"domain.n_paired": 49}, "domain.n_paired"),
        ({"experiment.sweep": {"n_paired": [10, 60]}}, "experiment.sweep.n_paired"),
        ({"domain.expert_goals": [[90, 80], [45, 90]]}, "domain.expert_goals"),  # off the 22.5 deg lattice
        ({"domain.expert_goals": [[0, 180], [45, 90]]}, "domain.expert_goals"),  # folded back: forbidden
        ({"domain.expert_goals": [[90, 90, 90], [45, 90]]}, "domain.expert_goals"),
        ({"domain.agent_goals": [[90, 90, 90]]}, "domain.agent_goals"),  # one per expert goal
        ({"domain.agent_goals": [[90, 90, 90], [0, 90, 270]]}, "domain.agent_goals"),  # tip on link 1
        ({"domain.agent_init": [0, 180, 0]}, "domain.agent_init"),
        ({"domain.eval_steps": 0}, "domain.eval_steps"),
    ],
)
def test_linkarms__validation_names_the_key(overrides, key):
    with pytest.raises(config.ConfigError) as err:
        arms_settings(**overrides)
    assert err.value.key == key


def test_linkarms__configurable_goals_are_accepted():
    s = arms_settings(**{"domain.expert_goals": [[90, 90], [45, 90], [0, 22.5]],
                         "domain.agent_goals": [[90, 90, 90], None, None]})
    assert s.domain.agent_goals[1:] == (None, None)


def test_linkarms__params_follow_the_configured_goals():
    """The one params pytree is built from the settings: goals, start, tip directions and optimal policies move
    with them (the third goal's tip, (1 + cos 22.5, sin 22.5), points at 11.25 deg)."""
    s = arms_settings(**{"domain.expert_goals": [[90, 90], [45, 90], [0, 22.5]],
                         "domain.agent_goals": [[90, 90, 90], None, None], "domain.agent_init": [-90, -90, -67.5]})
    p = L.build_params(s)
    np.testing.assert_array_equal(np.asarray(p.expert_states)[np.asarray(p.expert_goal)], [[4, 4], [2, 4], [0, 1]])
    np.testing.assert_array_equal(np.asarray(p.agent_goal)[1:], [-1, -1])
    np.testing.assert_array_equal(np.asarray(p.agent_states)[int(p.agent_init)], [12, 12, 13])
    np.testing.assert_allclose(np.rad2deg(np.asarray(p.expert_direction)), [90.0, 67.5, 11.25], atol=1e-4)
    assert p.expert_opt_mask.shape == (3, 240, 9) and p.agent_opt_mask.shape == (3, 3344, 27)
    assert bool(jnp.all(p.agent_opt_mask[1:])) and not bool(jnp.all(p.agent_opt_mask[0]))
    for c in range(3):  # staying at its goal is optimal for the expert, and not everywhere else
        assert bool(p.expert_opt_mask[c, int(p.expert_goal[c]), L.EXPERT_STAY])
        assert not bool(jnp.all(p.expert_opt_mask[c, :, L.EXPERT_STAY]))


@pytest.mark.parametrize("arg, key", [("domain.n_paired=49", "domain.n_paired"),
                                      ("domain.expert_goals=[[90,80],[45,90]]", "domain.expert_goals")])
def test_linkarms__cli_rejects_bad_config_with_one_line(tmp_path, arg, key):
    proc = run_cli([arg], tmp_path / "run", timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0], proc.stderr
    assert not (tmp_path / "run" / "results.json").exists()


# --- one small run through the CLI --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("linkarms_cli")
    umask = os.umask(0o022)  # the run inherits it: its figures must get 0644 like every other output
    try:
        proc = run_cli(SMALL, run_dir)
    finally:
        os.umask(umask)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return run_dir, proc


def _csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_linkarms_cli__writes_table4_and_figures(cli_run):
    run_dir, proc = cli_run
    assert "Table IV" in proc.stdout
    for name in ("table4.csv", "table4.md", "table4_direction.csv", "table4_direction.md", "results.json"):
        assert (run_dir / name).is_file(), name
    for name in ("fig3_pairs.png", "fig4_posture.png"):
        assert (run_dir / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert os.stat(run_dir / name).st_mode & 0o777 == 0o644, name  # from the umask, as every output
    with open(run_dir / "table4.csv") as fh:
        # jaxal's columns, then the paper's (condition a is the paper's Table IV; jaxal.paper)
        assert fh.readline().strip() == "method,condition,metric,mean,sd,n," + ",".join(paper.CSV_COLUMNS)
    rows = _csv(run_dir / "table4.csv")
    keys = {(r["method"], r["condition"], r["metric"]) for r in rows}
    expected = {(m, c, e) for m in METHODS for c in "ab" for e in L.END_METRICS if (m, c) != ("Optimal", "b")}
    assert keys == expected and len(rows) == len(expected)  # no Optimal for b (no agent ground truth)
    assert all(r["n"] == "2" for r in rows)
    direction = {(r["method"], r["condition"], r["metric"]) for r in _csv(run_dir / "table4_direction.csv")}
    assert ("Proposed", "b", "direction_match") in direction


def test_linkarms_cli__optimal_is_exact(cli_run):
    run_dir, _ = cli_run
    rows = {(r["method"], r["condition"], r["metric"]): r for r in _csv(run_dir / "table4.csv")}
    for metric, value in zip(L.END_METRICS, STRAIGHT_UP, strict=True):
        r = rows[("Optimal", "a", metric)]
        assert (float(r["mean"]), float(r["sd"])) == (value, 0.0), r
    res = json.loads((run_dir / "results.json").read_text())
    assert res["batch_shape"] == [2, 6, 1, 2] and res["conditions"] == ["a", "b"]
    opt = res["per_repetition"]["a"]["Optimal"]
    assert opt["goal_reached"] == [1.0, 1.0] and all(opt["terminal_fixed"])
    assert res["summary"]["reirl_nonfinite_steps"] == 0 and res["summary"]["lscde_fallbacks"] == 0
