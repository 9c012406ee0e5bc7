"""jaxal.from_gymnasium (jaxal/gym.py): gymnasium's toy-text models as stochastic tabular MDPs, and its errors."""

import copy

import gymnasium as gym
import jax
import numpy as np
import pytest
from gymnasium import spaces

import jaxal
from jaxal import gym as jgym
from jaxal.core import mdp


def _dense_from_P(table, S, A):
    P = np.zeros((S, A, S))
    R = np.zeros((S, A))
    for s in range(S):
        for a in range(A):
            for p, s2, r, _ in table[s][a]:
                P[s, a, s2] += p
                R[s, a] += p * r
    return P, R


def test_gym__frozenlake_8x8_slippery_model_is_env_P():
    env = gym.make("FrozenLake-v1", map_name="8x8", is_slippery=True)
    model, out = jgym.read_gymnasium(env)
    assert isinstance(jaxal.from_gymnasium(env), jaxal.TabularMDP)
    np.testing.assert_array_equal(jaxal.from_gymnasium(env).next_state, model.next_state)
    assert (model.n_states, model.n_actions, model.next_state.shape[2]) == (64, 4, 3)
    P, R = _dense_from_P(env.unwrapped.P, 64, 4)
    np.testing.assert_allclose(mdp.dense_transitions(model.next_state, model.prob), P, atol=1e-7)
    np.testing.assert_allclose(np.sum(model.prob * out.reward, axis=-1), R, atol=1e-7)
    desc = env.unwrapped.desc.reshape(-1)
    np.testing.assert_array_equal(out.terminal, np.isin(desc, [b"H", b"G"]))  # holes and the goal end an episode
    np.testing.assert_array_equal(model.initial, (desc == b"S").astype(float))
    # the goal's reward 1 is on the transitions into it, and every row of the model sums to 1
    goal = int(np.flatnonzero(desc == b"G")[0])
    assert np.all(out.reward[model.next_state != goal] == 0)
    assert np.all(out.reward[(model.next_state == goal) & (model.prob > 0) & ~out.terminal[:, None, None]] == 1)
    mdp.check_successor_lists(model.next_state, model.prob)
    # it solves: the greedy policy of "reward 1 in the goal" has a positive value at the start
    reward = np.eye(64, dtype=np.float32)[goal]
    V, _ = mdp.value_iteration_stochastic(model.next_state, model.prob, reward, 0.98, 2000, 1e-6)
    assert 0 < float(V[0]) < float(V[goal])


def test_gym__terminal_states_become_absorbing_unless_asked_not_to():
    env = gym.make("CliffWalking-v1")
    model, out = jgym.read_gymnasium(env)
    goal = 47
    assert np.flatnonzero(out.terminal).tolist() == [goal]
    assert np.all(model.next_state[goal, :, 0] == goal) and np.all(model.prob[goal, :, 0] == 1)
    assert np.all(out.reward[goal] == 0)
    raw = jaxal.from_gymnasium(env, absorbing=False)
    P, _ = _dense_from_P(env.unwrapped.P, 48, 4)
    np.testing.assert_allclose(mdp.dense_transitions(raw.next_state, raw.prob), P)  # P's own rows, the goal's too
    assert not np.all(raw.next_state[goal, :, 0] == goal)
    np.testing.assert_array_equal(model.initial, np.eye(48)[36])


def test_gym__taxi_model_and_start_distribution():
    env = gym.make("Taxi-v4")
    model, out = jgym.read_gymnasium(env)
    assert (model.n_states, model.n_actions) == (500, 6)
    np.testing.assert_allclose(model.initial, env.unwrapped.initial_state_distrib)
    assert out.terminal.sum() == 4 and np.all(model.initial[out.terminal] == 0)  # the drop-off states


class _ModelEnv(gym.Env):
    """A two-state environment with a model P and no published start distribution."""

    def __init__(self, observation_space=None, P=None):
        self.observation_space = observation_space or spaces.Discrete(2)
        self.action_space = spaces.Discrete(1)
        self.P = P if P is not None else {0: {0: [(0.5, 0, 0.0, False), (0.5, 1, 1.0, True)]},
                                          1: {0: [(1.0, 1, 0.0, True)]}}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return int(self.np_random.random() < 0.25), {}

    def step(self, action):
        raise NotImplementedError


def test_gym__state_features_are_the_learners_and_checked():
    env = gym.make("FrozenLake-v1", map_name="4x4")
    cells = np.stack(np.divmod(np.arange(16), 4), axis=1)
    model = jaxal.from_gymnasium(env, cells)
    np.testing.assert_array_equal(model.state_features, cells)
    assert model.state_features.dtype == np.float32 and int(model.stay_action) == -1
    assert jaxal.from_gymnasium(env).state_features.shape == (16, 0)  # gymnasium gives none
    with pytest.raises(ValueError, match=r"state_features: expected \[S, dy\] with S = 16, got shape \[15, 2\]"):
        jaxal.from_gymnasium(env, cells[:15])


def test_gym__start_distribution_from_resets_and_padding_branches():
    model = jaxal.from_gymnasium(_ModelEnv(), n_resets=4000)
    assert abs(model.initial[1] - 0.25) < 4 * np.sqrt(0.25 * 0.75 / 4000)
    assert model.next_state.shape == (2, 1, 2)
    np.testing.assert_array_equal(model.prob[1, 0], [1.0, 0.0])  # padded at probability 0


class _NoModel(gym.Env):
    observation_space = spaces.Discrete(3)
    action_space = spaces.Discrete(2)


@pytest.mark.parametrize("make_env, message", [
    (lambda: gym.make("CartPole-v1"), r"env: CartPoleEnv has no transition model env.unwrapped.P"),
    (lambda: _NoModel(), r"env: _NoModel has no transition model"),
    (lambda: _ModelEnv(spaces.Box(0.0, 1.0, (2,))), r"env.observation_space: a Discrete space is needed"),
    (lambda: _ModelEnv(spaces.Discrete(2, start=1)), r"env.observation_space: a Discrete space starting at 0"),
    (lambda: _ModelEnv(P={0: {0: [(0.5, 0, 0.0, False), (0.4, 1, 0.0, False)]}, 1: {0: [(1.0, 1, 0.0, True)]}}),
     r"env.unwrapped.P: the probabilities of state 0, action 0 sum to 0.9, not 1"),
    (lambda: _ModelEnv(P={0: {0: [(1.0, 0, 0.0, False)]}}), r"env.unwrapped.P: no entry for state 1 of 2"),
    (lambda: _ModelEnv(P={0: {0: [(1.0, 5, 0.0, False)]}, 1: {0: [(1.0, 1, 0.0, True)]}}),
     r"env.unwrapped.P: successor states must lie in 0..1"),
])
def test_gym__bad_environments_are_refused_naming_the_argument(make_env, message):
    with pytest.raises(ValueError, match=message):
        jaxal.from_gymnasium(make_env())


def test_gym__a_tampered_frozenlake_is_refused():
    env = gym.make("FrozenLake-v1", map_name="4x4", is_slippery=True)
    env.unwrapped.P = copy.deepcopy(env.unwrapped.P)
    p, s2, r, t = env.unwrapped.P[4][2][0]
    env.unwrapped.P[4][2][0] = (p + 0.2, s2, r, t)
    with pytest.raises(ValueError, match=r"env.unwrapped.P: the probabilities of state 4, action 2 sum to 1.2"):
        jaxal.from_gymnasium(env)


def test_gym__the_model_runs_through_the_jitted_kernels():
    model = jaxal.from_gymnasium(gym.make("FrozenLake-v1", map_name="4x4", is_slippery=True))
    mask = np.ones((16, 4), bool)
    traj = jax.jit(mdp.sample_trajectories_stochastic, static_argnums=5)(
        jax.random.key(0), model.next_state, model.prob, mask, np.zeros(200, np.int32), 30)
    P = mdp.dense_transitions(model.next_state, model.prob)
    s, s2 = np.asarray(traj[:, :-1]).ravel(), np.asarray(traj[:, 1:]).ravel()
    assert np.all(P[s, :, s2].max(axis=1) > 0)  # every sampled step is a transition of the environment
