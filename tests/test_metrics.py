"""Metrics (jaxal/core/metrics.py; docs/design.md 3.5): the paper's policy loss with ties, the classical policy
loss, tied maxima, and the moving average, against reference/mdp_ref.py and NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal.core import mdp, metrics
from jaxal.domains import grid3d2d
from reference import mdp_ref

GAMMA = 0.98
SHAPE = (6, 5)
S = 30
N_SWEEPS = 400
NS, COORDS, STAY = mdp.grid_next_state(SHAPE)


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="module")
def loss_tables():
    """Vbar for every goal (value iteration of the float64 reference) and the loss table for all true goals."""
    vbar = np.stack([mdp_ref.normalised_optimal_value(NS, g, GAMMA, N_SWEEPS) for g in range(S)])
    with jax.enable_x64(True):
        table = jax.jit(metrics.policy_loss_table)(vbar, jnp.arange(S))
        return np.asarray(vbar), np.asarray(table)


@pytest.mark.parametrize(
    ("shape", "gamma", "n_sweeps"), [(SHAPE, GAMMA, N_SWEEPS), ((4, 3, 5), 0.9, 7), (SHAPE, 0.0, 5)]
)
def test_metrics__grid_closed_form_vbar_equals_value_iteration(x64, shape, gamma, n_sweeps):
    """grid3d2d builds its loss table from Vbar in closed form; it must be the value iterations' Vbar, also where
    few sweeps leave far states at 0 (4 x 3 x 5 with 7 sweeps: Chebyshev distances up to 4 < 7, and 2 sweeps below)
    and at gamma = 0."""
    ns, coords, _ = mdp.grid_next_state(shape)
    for n in (n_sweeps, 2):
        vi = np.stack([mdp_ref.normalised_optimal_value(ns, g, gamma, n) for g in range(ns.shape[0])])
        closed = grid3d2d.normalised_goal_values(coords, gamma, n)
        np.testing.assert_allclose(closed, vi, rtol=1e-12, atol=1e-15)
        if n == 2:
            assert np.any(closed == 0.0) and np.all(closed[np.abs(coords[:, None] - coords[None]).max(-1) >= 2] == 0)


def test_metrics__grid_domain_loss_table_is_the_value_iteration_table():
    from jaxal import config

    s = config.load({"domain": {"name": "grid3d2d", "expert_shape": [6, 5, 4], "agent_shape": [6, 5],
                                "goals": [[2, 3, 1], [6, 5, 4]], "n_paired": 20},
                     "lscde": {"n_kernels": 20}, "vi": {"n_sweeps": 300}})
    table = np.asarray(grid3d2d.build_params(s).loss_table)
    ns, _, _ = mdp.grid_next_state((6, 5))
    vbar = np.stack([mdp_ref.normalised_optimal_value(ns, g, 0.98, 300) for g in range(30)])
    goals = jnp.array([1 * 5 + 2, 5 * 5 + 4])  # the agent goals (2, 3), (6, 5), 1-based
    expect = np.asarray(metrics.policy_loss_table(jnp.asarray(vbar, jnp.float32), goals))
    assert table.dtype == np.float32 and table.shape == expect.shape
    np.testing.assert_allclose(table, expect, rtol=1e-5, atol=1e-6)
    assert table[0, 7] == 0.0 and table[1, 29] == 0.0


def test_metrics__policy_loss_table(x64, loss_tables):
    vbar, table = loss_tables
    expect = np.array([[np.abs(vbar[g] - vbar[h]).mean() for h in range(S)] for g in range(S)])
    np.testing.assert_allclose(table, expect, rtol=1e-13, atol=1e-15)
    assert np.all(np.diag(table) == 0.0)
    sub = np.asarray(jax.jit(metrics.policy_loss_table)(jnp.asarray(vbar), jnp.array([3, 17])))
    np.testing.assert_allclose(sub, table[[3, 17]], rtol=1e-13, atol=1e-16)


@pytest.mark.parametrize("case", ["unique", "tied", "near_tie", "constant", "negative"])
def test_metrics__policy_loss_with_ties_matches_reference(x64, loss_tables, case):
    _, table = loss_tables
    rng = np.random.default_rng(0)
    reward = rng.uniform(0, 1, S)
    if case == "unique":
        hats = [int(np.argmax(reward))]
    elif case == "tied":
        hats = [2, 11, 29]
        reward[hats] = 1.5
    elif case == "near_tie":  # within the relative tolerance (1e-6 of max |R|) of the maximum: tied
        hats = [5, 20]
        reward[5], reward[20] = 2.0, 2.0 * (1 - 1e-7)
        reward[8] = 2.0 * (1 - 1e-4)  # not tied
    elif case == "constant":
        reward[:] = 0.0
        hats = list(range(S))
    else:  # negative rewards: the tolerance is relative to max |R|
        reward = -1.0 - reward
        reward[[4, 9]] = -0.5
        hats = [4, 9]
    ties = np.asarray(metrics.argmax_ties(jnp.asarray(reward)))
    np.testing.assert_array_equal(np.flatnonzero(ties), hats)
    g = 13
    loss = float(jax.jit(metrics.policy_loss)(table[g], reward))
    ref = mdp_ref.policy_loss(NS, g, hats, GAMMA, N_SWEEPS)
    np.testing.assert_allclose(loss, ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(loss, np.mean(table[g, hats]), rtol=1e-13)
    if case == "unique":
        assert loss > 0
        assert float(metrics.policy_loss(jnp.asarray(table[g]), jnp.asarray(np.eye(S)[g]))) == 0.0
    # the terminal state (Table II) is the mean over the tied states
    np.testing.assert_allclose(metrics.tied_mean(jnp.asarray(COORDS, jnp.float64), jnp.asarray(reward)),
                               COORDS[hats].mean(0), rtol=1e-13)


def test_metrics__policy_loss_float32():
    """The experiment's dtype: float32 rewards with a float32 loss table."""
    with jax.enable_x64(False):
        vbar = jnp.asarray(grid3d2d.normalised_goal_values(COORDS, GAMMA, N_SWEEPS), jnp.float32)
        table = metrics.policy_loss_table(vbar, jnp.arange(S))
        reward = np.zeros(S, np.float32)
        reward[[7, 8]] = 0.3
        loss = float(metrics.policy_loss(table[21], jnp.asarray(reward)))
    np.testing.assert_allclose(loss, mdp_ref.policy_loss(NS, 21, [7, 8], GAMMA, N_SWEEPS), rtol=1e-5)


@pytest.mark.parametrize("case", ["random", "constant", "other_goal", "true"])
def test_metrics__policy_loss_classic_matches_reference(x64, case):
    g = int(mdp_ref.grid_index(SHAPE, (2, 4)))
    rng = np.random.default_rng(1)
    if case == "random":
        r_hat = rng.normal(size=S)
    elif case == "constant":
        r_hat = np.zeros(S)
    elif case == "other_goal":
        r_hat = np.eye(S)[int(mdp_ref.grid_index(SHAPE, (6, 1)))]
    else:
        r_hat = np.eye(S)[g]
    r_true = np.eye(S)[g]

    @jax.jit
    def classic(r_hat):
        # 1000 sweeps: V* is then within gamma^1000 of the exact V^pi it is compared with
        v_star, _ = mdp.value_iteration(NS, r_true, GAMMA, 1000)
        v_hat, _ = mdp.value_iteration(NS, r_hat, GAMMA, 1000)
        policy = mdp.greedy_policy(mdp.bellman_q(NS, r_hat, v_hat, GAMMA), STAY)
        return metrics.policy_loss_classic(NS, r_true, v_star, policy, GAMMA)

    loss = float(classic(r_hat))
    ref = mdp_ref.policy_loss_classic(NS, g, r_hat, STAY, GAMMA, 1000)
    np.testing.assert_allclose(loss, ref, rtol=1e-9, atol=1e-12)
    if case == "true":
        assert loss < 1e-8
    else:
        assert loss > 0.01


@pytest.mark.parametrize("window", [1, 3, 7, 40, 60])
def test_metrics__moving_average_matches_numpy(window):
    rng = np.random.default_rng(2)
    x = rng.normal(size=(3, 40)).astype(np.float32)
    out = np.asarray(jax.jit(metrics.moving_average, static_argnums=1)(jnp.asarray(x), window))
    expect = np.array([[row[max(0, i - window + 1) : i + 1].mean() for i in range(40)] for row in x])
    assert out.shape == x.shape
    np.testing.assert_allclose(out, expect, rtol=1e-5, atol=1e-5)
    # one curve (no batch axis)
    np.testing.assert_allclose(metrics.moving_average(jnp.asarray(x[0]), window), expect[0], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("reward,half,constant,stable", [
    ([0.0, 2.0, 1.0], [0.0, 1.0, 0.5], False, True),  # the same maximiser at half the iterations
    ([0.0, 2.0, 1.0], [3.0, 1.0, 0.5], False, False),  # another maximiser
    ([1.0, 1.0, 1.0], [1.0, 1.0, 1.0], True, True),  # constant: every state tied
    ([1.0, 1.0, 1.0], [0.0, 1.0, 0.0], True, False),
])
def test_reward_flags__constant_and_stable_argmax(reward, half, constant, stable):
    flags = metrics.reward_flags(metrics.argmax_ties(jnp.asarray(reward)), jnp.asarray(half))
    assert list(flags) == ["constant_reward", "argmax_stable"]
    assert bool(flags["constant_reward"]) is constant and bool(flags["argmax_stable"]) is stable
