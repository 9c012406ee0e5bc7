"""Tabular MDP kernels (jaxal/core/mdp.py; docs/design.md 3.4) against reference/mdp_ref.py, the closed
form of the king-move grid, pymdptoolbox, and NumPy loops."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxal.core import mdp
from reference import mdp_ref

GAMMA = 0.98
_vi = jax.jit(mdp.value_iteration, static_argnums=3)
_eval = jax.jit(mdp.evaluate_policy, static_argnums=4)
_greedy = jax.jit(mdp.greedy_policy, static_argnums=1)
_sample = jax.jit(mdp.sample_trajectories, static_argnums=4)
_counts = jax.jit(mdp.discounted_visit_counts, static_argnums=1)


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


def _onehot(S, g, dtype=np.float32):
    r = np.zeros(S, dtype)
    r[g] = 1.0
    return r


def _random_mdp(seed, S=12, A=4):
    """A general deterministic MDP whose actions lead to distinct states (so a transition names its action)."""
    rng = np.random.default_rng(seed)
    return np.stack([rng.choice(S, A, replace=False) for _ in range(S)]).astype(np.int32)


# ---------------------------------------------------------------- grid


@pytest.mark.parametrize("shape", [(15, 15), (4, 3, 5), (6,)])
def test_mdp__grid_next_state_matches_reference(shape):
    ns, coords, stay = mdp.grid_next_state(shape)
    ns_ref, stay_ref = mdp_ref.grid_next_state(shape)
    assert ns.dtype == np.int32 and coords.dtype == np.int32
    np.testing.assert_array_equal(ns, ns_ref)
    assert stay == stay_ref
    np.testing.assert_array_equal(coords + 1, mdp_ref.grid_coords(shape))
    np.testing.assert_array_equal(ns[:, stay], np.arange(ns.shape[0]))


@pytest.mark.parametrize("goal", [(7, 7), (12, 3), (1, 15)])
def test_mdp__value_iteration_matches_closed_form(goal):
    """V(s) = gamma^chebyshev(s, g) / (1 - gamma) on the 15 x 15 king-move grid, reward 1 at g (float32)."""
    ns, _, _ = mdp.grid_next_state((15, 15))
    g = int(mdp_ref.grid_index((15, 15), goal))
    V, residual = _vi(ns, _onehot(225, g), np.float32(GAMMA), 1000)
    assert V.dtype == jnp.float32
    np.testing.assert_allclose(V, mdp_ref.grid_value_closed_form((15, 15), goal, GAMMA), rtol=2e-5)
    assert float(residual) < 1e-5


def test_mdp__value_iteration_float64_matches_reference_and_closed_form(x64):
    shape = (6, 5, 4)
    ns, _, _ = mdp.grid_next_state(shape)
    g = int(mdp_ref.grid_index(shape, (2, 5, 4)))
    V, res = _vi(ns, _onehot(ns.shape[0], g, np.float64), GAMMA, 1000)
    np.testing.assert_allclose(V, mdp_ref.grid_value_closed_form(shape, (2, 5, 4), GAMMA), rtol=0, atol=1e-7)
    assert float(res) < 2e-9
    r = np.random.default_rng(0).normal(size=ns.shape[0])
    for n_sweeps in (1, 2, 37):
        V, res = _vi(ns, r, GAMMA, n_sweeps)
        V_ref, res_ref = mdp_ref.value_iteration(ns, r, GAMMA, n_sweeps, return_residual=True)
        np.testing.assert_allclose(V, V_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(res, res_ref, rtol=1e-10)


@pytest.mark.parametrize("shape,reward", [((15, 15), "goal"), ((7, 6), "random")])
def test_mdp__value_iteration_policy_agrees_with_pymdptoolbox(x64, shape, reward):
    """pymdptoolbox stops by its span rule as soon as V_n - V_{n-1} is constant (see mdp_ref.mdptoolbox_check), so
    its V is ours minus a constant; its policy, evaluated exactly, has our optimal value, and each of its actions is
    among our tied optimal actions."""
    import mdptoolbox.mdp

    ns, _, stay = mdp.grid_next_state(shape)
    S, A = ns.shape
    rng = np.random.default_rng(1)
    r = _onehot(S, int(mdp_ref.grid_index(shape, (7, 7))), np.float64) if reward == "goal" else rng.uniform(0, 1, S)
    P = [sp.csr_matrix((np.ones(S), (np.arange(S), ns[:, a])), shape=(S, S)) for a in range(A)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its input check compares sparse matrices with 0
        vi = mdptoolbox.mdp.ValueIteration(P, np.repeat(r[:, None], A, axis=1), GAMMA, epsilon=1e-12, max_iter=100000)
        vi.run()
    pi_tb = np.asarray(vi.policy, np.int32)
    V, _ = _vi(ns, r, GAMMA, 2000)  # converged: gamma^2000 / (1 - gamma) ~ 1e-16
    V = np.asarray(V)
    np.testing.assert_allclose(_eval(ns, pi_tb, r, GAMMA, 12), V, rtol=0, atol=1e-6)
    Q = mdp.bellman_q(ns, r, V, GAMMA)
    assert np.all(np.asarray(mdp.near_optimal_actions(Q))[np.arange(S), pi_tb])
    shift = V - np.asarray(vi.V)
    assert shift.max() - shift.min() < 1e-9
    # our greedy policy has the same value as the toolbox's
    np.testing.assert_allclose(_eval(ns, _greedy(Q, stay), r, GAMMA, 12), V, rtol=0, atol=1e-6)


def test_mdp__value_iteration_under_vmap_equals_one_at_a_time(x64):
    """The experiment vmaps value iteration over rewards (and gammas): the batch must equal the loop."""
    ns, _, _ = mdp.grid_next_state((5, 4))
    rng = np.random.default_rng(3)
    rewards = rng.normal(size=(6, 20))
    gammas = np.array([0.5, 0.9, 0.98, 0.7, 0.95, 0.0])
    loop = [mdp_ref.value_iteration(ns, r, g, 50, return_residual=True) for r, g in zip(rewards, gammas, strict=True)]
    vi_batch = jax.jit(lambda r, g: jax.vmap(lambda ri, gi: mdp.value_iteration(ns, ri, gi, 50))(r, g))
    V, res = vi_batch(rewards, gammas)
    np.testing.assert_allclose(V, np.stack([v for v, _ in loop]), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res, [r for _, r in loop], rtol=1e-9, atol=1e-15)
    # a shared gamma (unbatched) too
    V1, _ = jax.jit(jax.vmap(lambda ri: mdp.value_iteration(ns, ri, 0.9, 50)))(rewards)
    expect = np.stack([mdp_ref.value_iteration(ns, r, 0.9, 50) for r in rewards])
    np.testing.assert_allclose(V1, expect, rtol=1e-12, atol=1e-12)


def test_mdp__value_iteration_to_tolerance_matches_reference(x64):
    """solve_values stops at the reference's sweep, with its values; the stopped V is within gamma / (1 - gamma)
    times the residual of the closed form; tol = 0 is the fixed count (until an exact fixed point)."""
    shape = (9, 8)
    ns, _, _ = mdp.grid_next_state(shape)
    solve = jax.jit(mdp.solve_values, static_argnums=(3, 4))
    g = int(mdp_ref.grid_index(shape, (2, 5)))
    rng = np.random.default_rng(5)
    for r in (_onehot(ns.shape[0], g, np.float64), rng.normal(size=ns.shape[0])):
        for tol in (1e-3, 1e-6, 1e-10):
            out = solve(ns, r, GAMMA, 5000, tol)
            V_ref, res_ref, n_ref = mdp_ref.value_iteration(ns, r, GAMMA, 5000, True, tol=tol, return_sweeps=True)
            assert int(out.sweeps) == n_ref < 5000
            np.testing.assert_allclose(out.values, V_ref, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(out.residual, res_ref, rtol=1e-9)
    for tol in (1e-3, 1e-6):
        out = solve(ns, _onehot(ns.shape[0], g, np.float64), GAMMA, 5000, tol)
        exact = mdp_ref.grid_value_closed_form(shape, (2, 5), GAMMA)
        assert np.abs(np.asarray(out.values) - exact).max() <= GAMMA / (1 - GAMMA) * float(out.residual)
    out = solve(ns, _onehot(ns.shape[0], g, np.float64), GAMMA, 40, 0.0)
    assert int(out.sweeps) == 40
    np.testing.assert_allclose(out.values, mdp_ref.value_iteration(ns, _onehot(ns.shape[0], g, np.float64), GAMMA, 40))


def test_mdp__value_iteration_to_tolerance_under_vmap_stops_each_member_on_its_own(x64):
    """Rewards whose discounts converge at different rates: each member's sweeps and values are those it gets alone
    (a member that has stopped is frozen while the others sweep on)."""
    ns, _, _ = mdp.grid_next_state((5, 4))
    rng = np.random.default_rng(4)
    rewards = rng.normal(size=(5, 20))
    gammas = np.array([0.5, 0.9, 0.98, 0.0, 0.95])
    out = jax.jit(jax.vmap(lambda r, gi: mdp.solve_values(ns, r, gi, 3000, 1e-8)))(rewards, gammas)
    for i in range(5):
        V_ref, res_ref, n_ref = mdp_ref.value_iteration(ns, rewards[i], gammas[i], 3000, True, tol=1e-8,
                                                         return_sweeps=True)
        assert int(out.sweeps[i]) == n_ref
        np.testing.assert_allclose(out.values[i], V_ref, rtol=1e-12, atol=1e-12)
    assert len(set(np.asarray(out.sweeps).tolist())) == 5


# ---------------------------------------------------------------- greedy policy and tie-breaking


def test_mdp__greedy_policy_tie_breaking():
    ns, _, stay = mdp.grid_next_state((15, 15))
    # a constant reward ties every action everywhere: stay wins
    V0, _ = _vi(ns, np.full(225, 0.3, np.float32), np.float32(GAMMA), 200)
    pi = np.asarray(_greedy(mdp.bellman_q(ns, np.full(225, 0.3, np.float32), V0, GAMMA), stay))
    assert np.all(pi == stay)
    # a goal at (12, 4): stay at the goal, lowest tied index elsewhere, as the oracle
    g = int(mdp_ref.grid_index((15, 15), (12, 4)))
    r = _onehot(225, g)
    V, _ = _vi(ns, r, np.float32(GAMMA), 1000)
    pi = np.asarray(_greedy(mdp.bellman_q(ns, r, V, np.float32(GAMMA)), stay))
    np.testing.assert_array_equal(pi, mdp_ref.greedy_policy(ns, np.asarray(V, np.float64), stay))
    assert pi[g] == stay
    assert pi[mdp_ref.grid_index((15, 15), (12, 10))] == 0  # (-1,-1), (0,-1), (+1,-1) tie: the lowest index
    assert pi[mdp_ref.grid_index((15, 15), (1, 1))] == 6  # (+1,-1) clipped to (+1,0) ties with (+1,+1): index 6
    # hand-made rows: stay within the relative tolerance wins; a stay 1e-4 below the best does not
    Q = np.array(
        [
            [0.0, 1.0, 2.0, 0.0, 1.0, 2.0, 0.0],  # 2 and 5 tie, stay (4) lower -> 2
            [5.0, 1.0, 5.0, 0.0, 5.0 * (1 - 1e-6), 0.0, 5.0],  # stay within rtol -> stay
            [5.0, 1.0, 5.0, 0.0, 5.0 * (1 - 1e-4), 0.0, 5.0],  # stay not within rtol -> 0
            [-3.0, -2.0, -2.0, -3.0, -2.0 * (1 + 1e-6), -3.0, -3.0],  # negative values: the tolerance is relative
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # all zero: stay
        ],
        np.float32,
    )
    np.testing.assert_array_equal(_greedy(jnp.asarray(Q), 4), [2, 4, 0, 4, 4])
    ties = np.asarray(mdp.near_optimal_actions(jnp.asarray(Q)))
    np.testing.assert_array_equal(ties[0], [0, 0, 1, 0, 0, 1, 0])
    np.testing.assert_array_equal(ties[2], [1, 0, 1, 0, 0, 0, 1])


# ---------------------------------------------------------------- policy evaluation


@pytest.mark.parametrize("gamma", [0.5, 0.9, GAMMA])
def test_mdp__evaluate_policy_matches_linear_solve(x64, gamma):
    rng = np.random.default_rng(2)
    for ns in (mdp.grid_next_state((7, 6))[0], _random_mdp(3, S=30, A=5)):
        S, A = ns.shape
        policy = rng.integers(0, A, S).astype(np.int32)
        r = rng.normal(size=S)
        V = _eval(ns, policy, r, gamma, 12)
        np.testing.assert_allclose(V, mdp_ref.evaluate_policy(ns, policy, r, gamma), rtol=1e-10, atol=1e-10)


def test_mdp__evaluate_policy_more_doublings_for_gamma_near_one(x64):
    """The neglected tail is gamma^(2^n) / (1 - gamma) max|R|: at gamma = 0.999, 2^16 steps are needed."""
    ns = _random_mdp(4, S=20, A=3)
    policy = np.zeros(20, np.int32)
    r = np.random.default_rng(5).uniform(size=20)
    V = _eval(ns, policy, r, 0.999, 16)
    np.testing.assert_allclose(V, mdp_ref.evaluate_policy(ns, policy, r, 0.999), rtol=1e-9)


def test_mdp__policy_successor_and_rollout():
    ns = _random_mdp(6)
    policy = np.random.default_rng(7).integers(0, 4, 12).astype(np.int32)
    succ = np.asarray(mdp.policy_successor(jnp.asarray(ns), jnp.asarray(policy)))
    np.testing.assert_array_equal(succ, ns[np.arange(12), policy])
    starts = np.arange(12, dtype=np.int32)
    final = np.asarray(jax.jit(mdp.rollout, static_argnums=2)(jnp.asarray(succ), jnp.asarray(starts), 7))
    expect = starts.copy()
    for _ in range(7):
        expect = succ[expect]
    np.testing.assert_array_equal(final, expect)


# ---------------------------------------------------------------- sampling


def test_mdp__sample_trajectories_respects_the_action_mask():
    S, A, M, H = 12, 4, 64, 15
    ns = _random_mdp(8, S, A)
    rng = np.random.default_rng(9)
    mask = rng.uniform(size=(S, A)) < 0.5
    mask[np.arange(S), rng.integers(0, A, S)] = True  # at least one action allowed everywhere
    starts = rng.integers(0, S, M).astype(np.int32)
    traj = np.asarray(_sample(jax.random.key(0), jnp.asarray(ns), jnp.asarray(mask), jnp.asarray(starts), H))
    assert traj.shape == (M, H) and traj.dtype == np.int32
    np.testing.assert_array_equal(traj[:, 0], starts)
    s, s_next = traj[:, :-1].ravel(), traj[:, 1:].ravel()
    action = np.argmax(ns[s] == s_next[:, None], axis=1)  # actions lead to distinct states: the action taken
    assert np.all(ns[s, action] == s_next)
    assert np.all(mask[s, action])
    # uniform among the allowed actions: from one state with 3 of 4 actions allowed
    mask1 = np.ones((S, A), bool)
    mask1[0, 2] = False
    first = np.asarray(
        _sample(jax.random.key(1), jnp.asarray(ns), jnp.asarray(mask1), jnp.zeros(3000, jnp.int32), 2)
    )[:, 1]
    counts = np.array([(first == ns[0, a]).sum() for a in range(A)])
    assert counts[2] == 0 and counts.sum() == 3000
    assert np.all(np.abs(counts[[0, 1, 3]] - 1000) < 120), counts  # sd ~26
    # different keys give different trajectories, the same key the same
    again = np.asarray(_sample(jax.random.key(0), jnp.asarray(ns), jnp.asarray(mask), jnp.asarray(starts), H))
    np.testing.assert_array_equal(again, traj)
    other = np.asarray(_sample(jax.random.key(7), jnp.asarray(ns), jnp.asarray(mask), jnp.asarray(starts), H))
    np.testing.assert_array_equal(other[:, 0], starts)
    assert np.mean(other[:, 1:] != traj[:, 1:]) > 0.2  # same starts, other walks


# ---------------------------------------------------------------- visit counts


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_mdp__discounted_visit_counts_match_numpy_loop(dtype):
    with jax.enable_x64(dtype == np.float64):
        rng = np.random.default_rng(10)
        traj = rng.integers(0, 9, (5, 11)).astype(np.int32)
        traj[:, 3:6] = 4  # repeated visits accumulate
        gamma = dtype(0.9)
        counts = np.asarray(_counts(jnp.asarray(traj), 10, jnp.asarray(gamma)))
        assert counts.dtype == dtype
        expect = np.zeros((5, 10))
        for m in range(5):
            for t in range(11):
                expect[m, traj[m, t]] += 0.9**t
        np.testing.assert_allclose(counts, expect, rtol=1e-6 if dtype == np.float32 else 1e-13)
        assert np.all(counts[:, 9] == 0)


# ---------------------------------------------------------------- properties


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), shift=st.floats(0.0, 5.0), gamma=st.floats(0.5, 0.95))
def test_mdp__value_iteration_is_monotone_in_the_reward(seed, shift, gamma):
    """r1 <= r2 elementwise -> V1 <= V2; a constant shift c of the reward shifts V by c (1 - gamma^n) / (1 - gamma)."""
    ns, _, _ = mdp.grid_next_state((4, 4))
    rng = np.random.default_rng(seed)
    r1 = rng.normal(size=16).astype(np.float32)
    r2 = r1 + rng.uniform(0, 2, 16).astype(np.float32) * (rng.uniform(size=16) < 0.5)
    g = np.float32(gamma)
    V1, _ = _vi(ns, r1, g, 60)
    V2, _ = _vi(ns, r2, g, 60)
    assert np.all(np.asarray(V2) >= np.asarray(V1) - 1e-5 * (1 + np.abs(V1)))
    V3, _ = _vi(ns, (r1 + np.float32(shift)).astype(np.float32), g, 60)
    expect = np.asarray(V1) + shift * (1 - gamma**60) / (1 - gamma)
    np.testing.assert_allclose(V3, expect, rtol=1e-5, atol=1e-4)
