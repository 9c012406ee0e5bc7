"""The FrozenLake domain (jaxal/domains/frozenlake.py): its tables, its config rules, the batch at tiny sizes, and
the success rate of learned policies computed from the model against rollouts with gymnasium's own env.step."""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal import config, registry
from jaxal.core import mdp, metrics, tabular
from jaxal.domains import frozenlake as fl
from jaxal.engine.batch import run_batch


def tiny_lake_dict(**overrides) -> dict:
    cfg = {
        "domain": {"name": "frozenlake", "goals": [[0, 7], [5, 7]], "n_paired": 30, "n_demos": 10, "horizon": 30},
        "lscde": {"n_kernels": 30, "sigma_grid": [0.3, 1.0, 3.0], "lambda_grid": [0.01, 0.1, 1.0]},
        "reirl": {"n_samples": 300, "n_iters": 200},
        "vi": {"n_sweeps": 1000},  # about 490 sweeps to vi.tol at gamma 0.98
        "experiment": {"n_reps": 2, "figures": False, "methods": ["Proposed", "LinearRegression", "Optimal",
                                                                  "Random"]},
    }
    for key, value in overrides.items():
        section, name = key.split(".", 1)
        cfg.setdefault(section, {})[name] = value
    return cfg


@pytest.fixture(scope="module")
def batch():
    s = config.load(tiny_lake_dict())
    dom = registry.get("frozenlake").build(s)
    return s, dom, run_batch(dom, s, config.hypers(s))


def test_frozenlake__is_registered_and_its_yaml_loads():
    assert "frozenlake" in registry.names()
    assert registry.get("frozenlake") is fl.SPEC
    s = config.load({"domain": {"name": "frozenlake"}})
    assert s.domain.map_name == "8x8" and s.domain.is_slippery is True


def test_frozenlake__the_expert_tables():
    cells = fl.lake("8x8")
    np.testing.assert_array_equal(cells, gym.make("FrozenLake-v1", map_name="8x8").unwrapped.desc)
    ns = fl.expert_next_state(cells)
    holes = np.flatnonzero(cells.reshape(-1) == b"H")
    walkable = ~np.isin(np.arange(64), holes)
    assert not np.isin(ns[walkable], holes).any()  # the expert never enters a hole
    np.testing.assert_array_equal(ns[:, 0], np.arange(64))  # action 0 stays
    assert ns[0, 3] == 1 and ns[0, 2] == 8 and ns[0, 1] == 0 and ns[0, 4] == 0  # right, down; clipped left, up
    assert ns[2 * 8 + 2, 3] == 2 * 8 + 2  # (2,2) -> (2,3) is a hole: stays
    x = fl.expert_positions(cells, 0.5, 30.0)
    # neighbouring cells are 0.5 m apart, and a step right is the frame's x axis turned by 30 degrees
    np.testing.assert_allclose(np.linalg.norm(x[1] - x[0]), 0.5, rtol=1e-6)
    np.testing.assert_allclose(x[1] - x[0], 0.5 * np.array([np.cos(np.pi / 6), np.sin(np.pi / 6)]), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(x[8] - x[0]), 0.5, rtol=1e-6)


@pytest.mark.parametrize("overrides, key, message", [
    ({"domain.goals": [[5, 6]]}, "domain.goals", "not a hole"),
    ({"domain.goals": [[8, 0]]}, "domain.goals", "on the 8x8 map"),
    ({"domain.goals": [[1, 1], [1, 1]]}, "domain.goals", "no repeated goal"),
    ({"domain.goals": []}, "domain.goals", "a non-empty list of goals"),
    ({"domain.goals": [[0, 4]], "domain.map_name": "4x4"}, "domain.goals", "on the 4x4 map"),
    ({"domain.map_name": "16x16"}, "domain.map_name", "one of ['4x4', '8x8']"),
    ({"domain.expert_cell_m": 0.0}, "domain.expert_cell_m", "metres per cell"),
    ({"domain.expert_angle_deg": 400.0}, "domain.expert_angle_deg", "[-360, 360]"),
    ({"domain.eval_steps": 0}, "domain.eval_steps", "an integer >= 1"),
    ({"domain.n_paired": 1}, "domain.n_paired", "an integer >= 2"),
])
def test_frozenlake__bad_config_names_the_key(overrides, key, message):
    cfg = tiny_lake_dict()
    for k, v in overrides.items():
        cfg["domain"][k.split(".", 1)[1]] = v
    with pytest.raises(config.ConfigError) as err:
        config.load(cfg)
    assert str(err.value).startswith(f"invalid config: {key}=") and message in str(err.value), str(err.value)


def test_frozenlake__the_batch_at_tiny_sizes(batch):
    s, dom, res = batch
    assert res.batch_shape == (2, 4, 1, 2)
    m = res.metrics
    for name in ("policy_loss_1e-2", "policy_loss_classic", "success_rate", "terminal_row", "terminal_col"):
        assert m[name].shape == (2, 4, 1, 2) and np.all(np.isfinite(m[name])), name
    assert np.all((m["success_rate"] >= 0) & (m["success_rate"] <= 1 + 1e-6))
    methods = list(s.experiment.methods)
    lin, rand = methods.index("LinearRegression"), methods.index("Random")
    # The expert's frame is a rotation and scaling of (row, col): the linear map is exact, so the estimated reward
    # peaks at the goal itself, and its greedy policy reaches the easy goal (0,7) more often than the random walk's.
    np.testing.assert_array_equal(m["policy_loss_1e-2"][:, lin], 0.0)
    goals = np.asarray(s.domain.goals, np.float64)
    np.testing.assert_array_equal(m["terminal_row"][:, lin, 0], np.repeat(goals[:, :1], 2, axis=1))
    np.testing.assert_array_equal(m["terminal_col"][:, lin, 0], np.repeat(goals[:, 1:], 2, axis=1))
    assert np.all(m["success_rate"][0, lin] > 0.6)
    assert np.all(m["success_rate"][0, lin] > m["success_rate"][0, rand])
    assert np.all(m["vi_sweeps"] < s.vi.n_sweeps)
    model, horizon = dom.tabular_model(dom.params)
    assert model.next_state.shape == model.prob.shape == (64, 4, 3) and model.psi is None  # one-hot
    assert horizon == s.domain.horizon
    np.testing.assert_allclose(np.sum(model.d0), 1.0, rtol=1e-6)
    tables = {t.name: t.metrics for t in fl.tables(s)}
    assert tables["table_success"] == ("success_rate",)


def _greedy(p, reward, gamma, s):
    """The domain's forward RL on ``reward`` (Algorithm 1, line 6, in its planning model)."""
    sol = tabular.solve(fl.planning_model(p, reward), reward, gamma, s.vi.n_sweeps, s.vi.tol)
    return sol.policy, sol.residual, sol.sweeps


def _gym_success(env, policy, goal, n_steps, n_episodes, seed):
    """Rollouts of a deterministic policy with env.step: the share of episodes that reach ``goal`` within
    ``n_steps`` steps of the reset (an episode also ends where gymnasium ends it)."""
    hits = 0
    for episode in range(n_episodes):
        s, _ = env.reset(seed=seed + episode)
        hit = s == goal
        for _ in range(n_steps):
            if hit:
                break
            s, _, terminated, truncated, _ = env.step(int(policy[s]))
            hit = s == goal
            if terminated or truncated:
                break
        hits += hit
    return hits / n_episodes


def test_frozenlake__model_success_rate_agrees_with_gymnasium_rollouts(batch):
    """The learned greedy policies (Proposed, repetition 0, each goal) and the true-reward optimal policy of a hard
    goal, rolled out 1000 times each with gymnasium's FrozenLake-v1: within 4 binomial sd of the model's exact
    success probability."""
    s, dom, res = batch
    p = dom.params
    gamma = jnp.float32(s.reirl.gamma)
    env = fl.make_env(s.domain)
    cases = []
    for c in range(len(dom.condition_labels)):
        reward = p.psi_table @ jnp.asarray(res.theta[c, 0, 0, 0])
        policy, _, _ = _greedy(p, reward, gamma, s)
        cases.append((policy, int(p.agent_goal[c]), float(res.metrics["success_rate"][c, 0, 0, 0])))
    hard = 7 * 8 + 5  # (7,5): about 0.14 even for the optimal policy
    policy, _, _ = _greedy(p, jax.nn.one_hot(hard, 64), gamma, s)
    cases.append((policy, hard, float(metrics.success_probability(p.agent.next_state, p.agent.prob, policy, p.start,
                                                                   hard, s.domain.eval_steps))))
    assert 0.05 < cases[-1][2] < 0.5  # a probability far from 0 and 1: the comparison can fail
    n = 1000
    for i, (policy, goal, model_rate) in enumerate(cases):
        rate = _gym_success(env, np.asarray(policy), goal, s.domain.eval_steps, n, seed=1000 * i)
        sd = np.sqrt(max(model_rate * (1 - model_rate), 1e-4) / n)
        assert abs(rate - model_rate) <= 4 * sd + 1e-3, (goal, rate, model_rate)


def test_frozenlake__optimal_policy_values_under_the_stochastic_model(batch):
    """v_star is the fixed point of the stochastic Bellman equation of "reach g": reward 1 at the goal, whose row
    is a self-loop (the episode ends there), so V*(g) = 1 / (1 - gamma) (a NumPy check)."""
    s, dom, _ = batch
    p = dom.params
    P = mdp.dense_transitions(p.agent.next_state, p.agent.prob)
    gamma = s.reirl.gamma
    for c in range(2):
        g = int(p.agent_goal[c])
        P_task = P.copy()
        P_task[g] = 0.0
        P_task[g, :, g] = 1.0
        r = np.eye(64)[g]
        V = np.asarray(p.v_star[c], np.float64)
        np.testing.assert_allclose(r + gamma * (P_task @ V).max(axis=1), V, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(V[g], 1.0 / (1.0 - gamma), rtol=1e-4)


def test_frozenlake__optimal_demonstrations_end_at_the_goal_and_recover_it(batch):
    """The Optimal baseline demonstrates "reach g": a walk that reaches g stays there (the episode ends, as the
    expert's demonstrations stay at their goal), while the environment itself (REIRL's samples) does not hold the
    learner at g. Its estimated reward then peaks at g in every repetition (with walks that slip off g again, it
    peaked on transit cells of the safe routes: docs/gymnasium.md)."""
    s, dom, res = batch
    p = dom.params
    for c in range(len(dom.condition_labels)):
        g = int(p.agent_goal[c])
        walks = np.asarray(dom.agent_demos(p, jax.random.PRNGKey(c), c, "optimal"))
        first = np.argmax(walks == g, axis=1)
        reached = np.any(walks == g, axis=1)
        assert reached.sum() >= 2, reached
        for w, t in zip(walks[reached], first[reached], strict=True):
            np.testing.assert_array_equal(w[t:], g)
        samples = np.asarray(dom.reirl_samples(p, jax.random.PRNGKey(10 + c)))
        at_g = samples[:, :-1] == g
        assert np.any(at_g & (samples[:, 1:] != g)), "REIRL's samples leave g: the environment is unchanged"
    opt = list(s.experiment.methods).index("Optimal")
    goals = np.asarray(s.domain.goals, np.float64)
    np.testing.assert_array_equal(res.metrics["terminal_row"][:, opt, 0], np.repeat(goals[:, :1], 2, axis=1))
    np.testing.assert_array_equal(res.metrics["terminal_col"][:, opt, 0], np.repeat(goals[:, 1:], 2, axis=1))
    np.testing.assert_array_equal(res.metrics["policy_loss_1e-2"][:, opt], 0.0)


def test_frozenlake__a_reward_that_peaks_at_the_goal_reaches_it_as_the_optimal_policy_does(batch):
    """The learner plans "reach the terminal state" (its episode ends at argmax R_hat, as the true task's ends at
    g): where R_hat peaks at g (Optimal, LinearRegression) the greedy policy's success rate is within 10 % of the
    true reward's optimal policy's, whatever R_hat is elsewhere (in the lake without that end, R_hat's values on
    other cells pulled it away: 0.07 / 0.03 at defaults, docs/gymnasium.md)."""
    s, dom, res = batch
    p = dom.params
    gamma = jnp.float32(s.reirl.gamma)
    methods = list(s.experiment.methods)
    for c in range(len(dom.condition_labels)):
        g = int(p.agent_goal[c])
        policy, _, _ = _greedy(p, jax.nn.one_hot(g, 64), gamma, s)
        best = float(metrics.success_probability(p.agent.next_state, p.agent.prob, policy, p.start, g,
                                                 s.domain.eval_steps))
        assert best > 0.8, best
        for name in ("Optimal", "LinearRegression"):
            rates = res.metrics["success_rate"][c, methods.index(name), 0]
            assert np.all(rates >= 0.9 * best), (name, g, rates, best)


def test_frozenlake__without_gymnasium_the_config_is_refused(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "gymnasium" else real(name, *a))
    with pytest.raises(config.ConfigError, match=r"invalid config: domain='frozenlake': needs the gymnasium package"):
        config.load(tiny_lake_dict())


def test_frozenlake__runs_from_the_cli(tmp_path):
    import json

    from tests.conftest import run_cli

    args = ["domain=frozenlake", "domain.goals=[[0,7]]", "domain.n_paired=20", "domain.n_demos=5", "domain.horizon=20",
            "reirl.n_samples=200", "reirl.n_iters=100", "lscde.n_kernels=20", "experiment.n_reps=2",
            "experiment.figures=false"]
    proc = run_cli(args, tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["domain"] == "frozenlake" and res["conditions"] == ["(0,7)"]
    for name in ("table1", "table1_classic", "table_success", "table2"):
        assert (tmp_path / f"{name}.md").exists(), name
    optimal = res["per_repetition"]["(0,7)"]["Optimal"]["success_rate"]
    assert len(optimal) == 2 and all(0.0 <= v <= 1.0 for v in optimal)
    bad = run_cli(["domain=frozenlake", "domain.goals=[[5,6]]"], tmp_path / "bad")
    assert bad.returncode == 2 and bad.stderr.strip().splitlines()[-1] == (
        "jaxal: error: invalid config: domain.goals=[5, 6]: a cell of the 8x8 map that is not a hole")
