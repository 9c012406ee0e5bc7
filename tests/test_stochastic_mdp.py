"""Stochastic tabular MDPs (jaxal/core/mdp.py, successor lists next_state/prob [S, A, B]): against pymdptoolbox and
float64 NumPy on a random stochastic MDP, sampled transition frequencies against the probabilities, and the
deterministic functions' results to the bit on a deterministic table written as one branch of probability 1."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jaxal.core import mdp, metrics

GAMMA = 0.9


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


def _random_dense(seed, S=10, A=3, max_branches=3):
    """A random stochastic MDP P[s, a, s'] with 1..max_branches successors per (s, a)."""
    rng = np.random.default_rng(seed)
    P = np.zeros((S, A, S))
    for s in range(S):
        for a in range(A):
            k = rng.integers(1, max_branches + 1)
            succ = rng.choice(S, k, replace=False)
            P[s, a, succ] = rng.dirichlet(np.ones(k))
    return P


def _random_table(seed, S=12, A=4):
    rng = np.random.default_rng(seed)
    return np.stack([rng.choice(S, A, replace=False) for _ in range(S)]).astype(np.int32)


def _np_value_iteration(P, r, gamma, n_sweeps):
    V = np.zeros(P.shape[0])
    for _ in range(n_sweeps):
        V = r + gamma * (P @ V).max(axis=1)
    return V


# ---------------------------------------------------------------- the representation


def test_stochastic__successor_lists_round_trip_and_pad_with_zero_probability():
    P = _random_dense(0)
    ns, prob = mdp.successor_lists(P)
    assert ns.dtype == np.int32 and prob.dtype == np.float32 and ns.shape == prob.shape == (10, 3, 3)
    np.testing.assert_allclose(mdp.dense_transitions(ns, prob), P, atol=1e-7)
    counts = (P > 0).sum(axis=-1)
    assert np.all((prob > 0).sum(axis=-1) == counts)  # padding has probability 0 ...
    assert np.all(P[np.arange(10)[:, None, None], np.arange(3)[None, :, None], ns] > 0)  # ... and a real successor
    ns1, prob1 = mdp.as_stochastic(_random_table(1))
    assert ns1.shape == prob1.shape == (12, 4, 1) and np.all(np.asarray(prob1) == 1)


@pytest.mark.parametrize("P, message", [
    (np.ones((3, 2, 4)) / 4, r"P: a dense transition tensor \[S, A, S\], got shape \[3, 2, 4\]"),
    (np.full((2, 1, 2), 0.4), r"P: the probabilities of state 0, action 0 sum to 0.8, not 1 \(2 such rows\)"),
    (np.array([[[1.5, -0.5]], [[0.0, 1.0]]]), "P: probabilities must be finite and >= 0"),
])
def test_stochastic__a_bad_dense_model_is_refused_naming_it(P, message):
    with pytest.raises(ValueError, match=message):
        mdp.successor_lists(P)


def test_stochastic__check_successor_lists_names_the_argument():
    ns, prob = mdp.successor_lists(_random_dense(2))
    mdp.check_successor_lists(ns, prob)
    with pytest.raises(ValueError, match="prob: the probabilities of state 4, action 1 sum to"):
        bad = prob.copy()
        bad[4, 1, 0] += 0.1
        mdp.check_successor_lists(ns, bad)
    with pytest.raises(ValueError, match="T: successor states must lie in 0..9"):
        bad = ns.copy()
        bad[0, 0, 0] = 10
        mdp.check_successor_lists(bad, prob, "T")
    with pytest.raises(ValueError, match=r"prob: next_state and prob must both be \[S, A, B\]"):
        mdp.check_successor_lists(ns[..., 0], prob)


# ---------------------------------------------------------------- against pymdptoolbox and NumPy


def _toolbox_inputs(P, r):
    A = P.shape[1]
    return np.transpose(P, (1, 0, 2)), np.repeat(r[:, None], A, axis=1)  # [A, S, S], R[s, a] = r(s)


@pytest.mark.parametrize("seed", [3, 4])
def test_stochastic__value_iteration_and_policy_agree_with_pymdptoolbox(x64, seed):
    """Policy iteration (exact evaluation by a linear solve) gives V*; our value iteration converges to it, and
    both the toolbox's value-iteration policy and our greedy policy are optimal (each action among our ties)."""
    import mdptoolbox.mdp

    P = _random_dense(seed, S=15, A=4)
    r = np.random.default_rng(seed).uniform(0, 1, 15)
    ns, prob = mdp.successor_lists(P, dtype=np.float64)
    T, R = _toolbox_inputs(P, r)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pi_it = mdptoolbox.mdp.PolicyIteration(T, R, GAMMA, max_iter=1000)
        pi_it.run()
        vi = mdptoolbox.mdp.ValueIteration(T, R, GAMMA, epsilon=1e-10, max_iter=100000)
        vi.run()
    solve = jax.jit(mdp.solve_values_stochastic, static_argnums=(4, 5))
    out = solve(ns, prob, r, GAMMA, 5000, 1e-13)
    V = np.asarray(out.values)
    np.testing.assert_allclose(V, np.asarray(pi_it.V), rtol=0, atol=1e-9)
    np.testing.assert_allclose(V, _np_value_iteration(P, r, GAMMA, int(out.sweeps)), rtol=1e-12, atol=1e-12)
    Q = mdp.bellman_q_stochastic(ns, prob, r, V, GAMMA)
    ties = np.asarray(mdp.near_optimal_actions(Q))
    for pi_tb in (np.asarray(pi_it.policy), np.asarray(vi.policy)):
        assert np.all(ties[np.arange(15), pi_tb])
    greedy = np.asarray(mdp.greedy_policy(Q, -1))
    np.testing.assert_array_equal(greedy, np.asarray(pi_it.policy))  # no ties on random rewards
    V_greedy = mdp.evaluate_policy_stochastic(ns, prob, greedy, r, GAMMA)
    np.testing.assert_allclose(V_greedy, np.asarray(pi_it.V), rtol=0, atol=1e-9)


@pytest.mark.parametrize("gamma", [0.5, GAMMA, 0.98])
def test_stochastic__policy_evaluation_agrees_with_pymdptoolbox(x64, gamma):
    import mdptoolbox.mdp

    P = _random_dense(5, S=20, A=3)
    rng = np.random.default_rng(6)
    r = rng.normal(size=20)
    policy = rng.integers(0, 3, 20)
    ns, prob = mdp.successor_lists(P, dtype=np.float64)
    T, R = _toolbox_inputs(P, r)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pit = mdptoolbox.mdp.PolicyIteration(T, R, gamma, policy0=policy)
        pit._evalPolicyMatrix()  # V^pi of policy0 by the toolbox's linear solve
    V = jax.jit(mdp.evaluate_policy_stochastic)(ns, prob, policy, r, gamma)
    np.testing.assert_allclose(V, np.asarray(pit.V), rtol=1e-9, atol=1e-9)


def test_stochastic__value_iteration_to_a_tolerance_and_under_vmap(x64):
    """The stopping rule of the deterministic solver (checked against NumPy); vmapped, each member stops alone."""
    P = _random_dense(7, S=12, A=3)
    ns, prob = mdp.successor_lists(P, dtype=np.float64)
    rng = np.random.default_rng(8)
    rewards = rng.normal(size=(4, 12))
    gammas = np.array([0.5, 0.9, 0.98, 0.0])

    def np_solve(r, g, tol):
        V, n = np.zeros(12), 0
        while True:
            V_new = r + g * (P @ V).max(axis=1)
            res, V, n = np.abs(V_new - V).max(), V_new, n + 1
            if res <= tol * np.abs(V).max() or n >= 3000:
                return V, res, n

    batch = jax.jit(jax.vmap(lambda r, g: mdp.solve_values_stochastic(ns, prob, r, g, 3000, 1e-8)))(rewards, gammas)
    for i in range(4):
        V_ref, res_ref, n_ref = np_solve(rewards[i], gammas[i], 1e-8)
        assert int(batch.sweeps[i]) == n_ref
        np.testing.assert_allclose(batch.values[i], V_ref, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(batch.residual[i], res_ref, rtol=1e-4, atol=1e-12)
        alone = mdp.solve_values_stochastic(ns, prob, rewards[i], gammas[i], 3000, 1e-8)
        np.testing.assert_array_equal(alone.values, batch.values[i])
    assert len(set(np.asarray(batch.sweeps).tolist())) == 4
    V, _ = mdp.value_iteration_stochastic(ns, prob, rewards[0], 0.9, 7)  # tol 0: exactly the fixed count
    np.testing.assert_allclose(V, _np_value_iteration(P, rewards[0], 0.9, 7), rtol=1e-6)


# ---------------------------------------------------------------- sampling


def test_stochastic__sampled_transitions_follow_the_probabilities():
    """Chi-square of the successors drawn from every (s, a) of a small MDP against prob (15 x 2 tests at 4000
    draws each; each must pass at the 1e-4 level)."""
    P = _random_dense(9, S=6, A=2, max_branches=4)
    ns, prob = mdp.successor_lists(P)
    sample = jax.jit(mdp.sample_trajectories_stochastic, static_argnums=5)
    n = 4000
    for s in range(6):
        for a in range(2):
            mask = np.zeros((6, 2), bool)
            mask[:, a] = True
            traj = np.asarray(sample(jax.random.key(10 * s + a), ns, prob, mask, jnp.full(n, s, jnp.int32), 2))
            assert np.all(traj[:, 0] == s)
            counts = np.bincount(traj[:, 1], minlength=6)
            support = P[s, a] > 0
            assert counts[~support].sum() == 0  # never a zero-probability branch
            if support.sum() > 1:
                p_value = stats.chisquare(counts[support], n * P[s, a, support]).pvalue
                assert p_value > 1e-4, (s, a, counts, P[s, a])


def test_stochastic__state_distributions_and_success_probability_match_numpy(x64):
    P = _random_dense(11, S=9, A=3)
    ns, prob = mdp.successor_lists(P, dtype=np.float64)
    rng = np.random.default_rng(12)
    policy = rng.integers(0, 3, 9)
    start = rng.dirichlet(np.ones(9))
    P_pi = P[np.arange(9), policy]
    ds = np.asarray(mdp.state_distributions(ns, prob, policy, start, 6))
    expect = [start]
    for _ in range(6):
        expect.append(expect[-1] @ P_pi)
    np.testing.assert_allclose(ds, np.stack(expect), rtol=1e-12, atol=1e-15)
    goal = 4
    absorbing = P_pi.copy()
    absorbing[goal] = 0
    absorbing[goal, goal] = 1  # the goal made absorbing: P(reached by step n) = d_n(goal)
    for n_steps in (0, 1, 5, 40):
        d = start @ np.linalg.matrix_power(absorbing, n_steps)
        hit = metrics.success_probability(ns, prob, policy, start, goal, n_steps)
        np.testing.assert_allclose(hit, d[goal], rtol=1e-12, atol=1e-15)


def test_stochastic__policy_loss_classic_stochastic_matches_numpy(x64):
    P = _random_dense(13, S=10, A=3)
    ns, prob = mdp.successor_lists(P, dtype=np.float64)
    true_reward = np.eye(10)[3]
    V_star = _np_value_iteration(P, true_reward, GAMMA, 2000)
    policy = np.random.default_rng(14).integers(0, 3, 10)
    V_pi = np.linalg.solve(np.eye(10) - GAMMA * P[np.arange(10), policy], true_reward)
    loss = metrics.policy_loss_classic_stochastic(ns, prob, true_reward, V_star, policy, GAMMA)
    np.testing.assert_allclose(loss, np.mean(np.abs(V_star - V_pi)) / V_star.max(), rtol=1e-9)


# ---------------------------------------------------------------- the deterministic special case, to the bit


@pytest.mark.parametrize("table", ["grid", "random"])
def test_stochastic__one_branch_gives_the_deterministic_results_to_the_bit(table):
    ns = mdp.grid_next_state((6, 5))[0] if table == "grid" else _random_table(15, S=20, A=4)
    S, A = ns.shape
    ns3, prob = mdp.as_stochastic(jnp.asarray(ns))
    rng = np.random.default_rng(16)
    rewards = rng.normal(size=(3, S)).astype(np.float32)
    rewards[0] = np.eye(S, dtype=np.float32)[5]
    gamma = np.float32(0.98)
    det_solve = jax.jit(mdp.solve_values, static_argnums=(3, 4))
    sto_solve = jax.jit(mdp.solve_values_stochastic, static_argnums=(4, 5))
    for r in rewards:
        for tol in (0.0, 1e-6):
            d, s = det_solve(ns, r, gamma, 300, tol), sto_solve(ns3, prob, r, gamma, 300, tol)
            np.testing.assert_array_equal(s.values, d.values)
            np.testing.assert_array_equal(s.residual, d.residual)
            assert int(s.sweeps) == int(d.sweeps)
        Qd = mdp.bellman_q(ns, r, d.values, gamma)
        Qs = mdp.bellman_q_stochastic(ns3, prob, r, d.values, gamma)
        np.testing.assert_array_equal(Qs, Qd)
        for stay in (0, A - 1):
            pi = mdp.greedy_policy(Qd, stay)
            np.testing.assert_array_equal(mdp.greedy_policy(Qs, stay), pi)
        policy = rng.integers(0, A, S).astype(np.int32)
        np.testing.assert_array_equal(
            jax.jit(mdp.evaluate_policy_stochastic)(ns3, prob, policy, r, gamma),
            jax.jit(mdp.evaluate_policy)(ns, policy, r, gamma),
        )
    # vmapped over rewards (the engine's layout): the same as the deterministic batch
    det_b = jax.jit(jax.vmap(lambda r: mdp.solve_values(ns, r, gamma, 300, 1e-6)))(rewards)
    sto_b = jax.jit(jax.vmap(lambda r: mdp.solve_values_stochastic(ns3, prob, r, gamma, 300, 1e-6)))(rewards)
    np.testing.assert_array_equal(sto_b.values, det_b.values)
    np.testing.assert_array_equal(sto_b.sweeps, det_b.sweeps)
    # trajectories: the same draws from the same key
    mask = rng.uniform(size=(S, A)) < 0.6
    mask[np.arange(S), rng.integers(0, A, S)] = True
    starts = rng.integers(0, S, 50).astype(np.int32)
    det_t = jax.jit(mdp.sample_trajectories, static_argnums=4)(jax.random.key(3), ns, mask, starts, 12)
    sto_t = jax.jit(mdp.sample_trajectories_stochastic, static_argnums=5)(jax.random.key(3), ns3, prob, mask, starts,
                                                                          12)
    np.testing.assert_array_equal(sto_t, det_t)
    np.testing.assert_array_equal(mdp.discounted_visit_counts(sto_t, S, gamma),
                                  mdp.discounted_visit_counts(det_t, S, gamma))
