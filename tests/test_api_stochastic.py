"""The public API on stochastic tabular MDPs (successor lists with probabilities, e.g. gymnasium's FrozenLake)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxal

gym = pytest.importorskip("gymnasium")


def numpy_value_iteration(next_state, prob, reward, gamma, n_sweeps):
    """Float64 reference: V <- R + gamma max_a sum_b p[s, a, b] V[next[s, a, b]], n_sweeps sweeps from 0."""
    ns, p, r = np.asarray(next_state), np.asarray(prob, np.float64), np.asarray(reward, np.float64)
    V = np.zeros(len(r))
    for _ in range(n_sweeps):
        V = r + gamma * np.max(np.sum(p * V[ns], axis=-1), axis=1)
    return V, r[:, None] + gamma * np.sum(p * V[ns], axis=-1)


@pytest.fixture(scope="module")
def lake():
    model = jaxal.from_gymnasium(gym.make("FrozenLake-v1", map_name="4x4", is_slippery=True))
    cells = np.stack(np.divmod(np.arange(16), 4), axis=1).astype(np.float32)
    return model, jaxal.tabular_mdp(model, cells)


def test_tabular_mdp_from_gymnasium__keeps_the_model(lake):
    model, learner = lake
    np.testing.assert_array_equal(learner.next_state, model.next_state)
    np.testing.assert_array_equal(learner.prob, model.prob)
    np.testing.assert_allclose(learner.initial, model.initial)  # FrozenLake starts at S (state 0)
    assert learner.n_states == 16 and learner.n_actions == 4 and int(learner.stay_action) == -1


def test_solve__stochastic_values_match_a_numpy_reference(lake):
    model, learner = lake
    reward = np.zeros(16, np.float32)
    reward[15], reward[5] = 1.0, -0.5
    sol = jaxal.solve(learner, reward, gamma=0.9, n_sweeps=300, tol=1e-9)
    V, Q = numpy_value_iteration(model.next_state, model.prob, reward, 0.9, 300)
    np.testing.assert_allclose(sol.values, V, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(sol.q, Q, rtol=1e-5, atol=1e-6)
    # Greedy: the lowest index among actions within 1e-5 (relative) of the best (no stay action).
    best = Q.max(axis=1, keepdims=True)
    np.testing.assert_array_equal(sol.policy, np.argmax(Q >= best - 1e-5 * np.abs(best), axis=1))
    V2, _ = jaxal.value_iteration(learner.next_state, reward, gamma=0.9, n_sweeps=300, tol=1e-9, prob=learner.prob)
    np.testing.assert_allclose(V2, V, rtol=1e-5, atol=1e-6)
    # The model itself goes into solve as read (no features needed).
    np.testing.assert_array_equal(jaxal.solve(model, reward, gamma=0.9, n_sweeps=300, tol=1e-9).policy, sol.policy)


def test_one_branch_of_probability_one_is_the_deterministic_mdp():
    # B = 1 runs the deterministic kernels; the same table padded with a branch of probability 0 runs the
    # stochastic ones (B = 2): the same values, policy and walks to the bit.
    grid = jaxal.grid_mdp((4, 3))
    assert grid.next_state.shape == (12, 9, 1) and np.all(np.asarray(grid.prob) == 1)
    padded = np.concatenate([np.asarray(grid.next_state)] * 2, axis=-1)
    stoch = jaxal.tabular_mdp(padded, grid.state_features, stay_action=int(grid.stay_action),
                              prob=np.concatenate([np.ones((12, 9, 1)), np.zeros((12, 9, 1))], axis=-1))
    reward = jax.random.normal(jax.random.key(1), (12,))
    a, b = jaxal.solve(grid, reward, gamma=0.95, n_sweeps=200), jaxal.solve(stoch, reward, gamma=0.95, n_sweeps=200)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    key = jax.random.key(2)
    np.testing.assert_array_equal(jaxal.sample_trajectories(key, grid, n=20, horizon=7),
                                  jaxal.sample_trajectories(key, stoch, n=20, horizon=7))


def test_sample_trajectories__stochastic_steps_follow_prob(lake):
    model, learner = lake
    policy = jnp.full((16,), 2, jnp.int32)  # always "right": from state 0 to 1 (1/3), 4 (1/3) or 0 (1/3)
    traj = jaxal.sample_trajectories(jax.random.key(3), learner, n=6000, horizon=2, policy=policy)
    assert np.all(np.asarray(traj[:, 0]) == 0)
    counts = np.bincount(np.asarray(traj[:, 1]), minlength=16)
    expected = np.zeros(16)
    np.add.at(expected, model.next_state[0, 2], model.prob[0, 2])
    sd = np.sqrt(6000 * expected * (1 - expected))
    assert np.all(np.abs(counts - 6000 * expected) <= 4 * sd + 1e-9), (counts, expected)
