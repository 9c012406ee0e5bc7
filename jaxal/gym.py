"""gymnasium environments as tabular learners: ``from_gymnasium(env)`` reads the transition model that gymnasium's
toy-text environments (FrozenLake, CliffWalking, Taxi) expose as ``env.unwrapped.P`` into jaxal's tabular MDP,
``jaxal.core.tabular.TabularMDP`` (successor lists with probabilities; docs/gymnasium.md).

``P[s][a]`` is a list of ``(probability, next state, reward, terminated)`` tuples. gymnasium itself is imported only
to check the spaces (it is an optional dependency: an environment exists only where it is installed).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from jaxal.core import mdp
from jaxal.core.tabular import TabularMDP

# Resets used to estimate the start distribution of an environment that does not publish it.
N_RESETS = 1000


class Outcomes(NamedTuple):
    """What gymnasium's model says about each outcome beyond the MDP (host NumPy arrays, ``read_gymnasium``).

    Fields:
      reward: float32[S, A, B] the environment's reward of each transition (the ground truth, if wanted).
      done: bool[S, A, B] whether the transition ends the episode (gymnasium's ``terminated``).
      terminal: bool[S] the states a terminating transition enters; with ``absorbing`` their rows are self-loops
        of reward 0, so a trajectory that ends stays where it ended.
    """

    reward: np.ndarray
    done: np.ndarray
    terminal: np.ndarray


# The name ``from_gymnasium``'s result was known by: it is the one tabular MDP type.
GymnasiumMDP = TabularMDP


def _discrete_size(space: Any, name: str) -> int:
    from gymnasium import spaces

    if not isinstance(space, spaces.Discrete):
        raise ValueError(f"{name}: a Discrete space is needed (a tabular learner), got {space!r}")
    if int(space.start) != 0:
        raise ValueError(f"{name}: a Discrete space starting at 0 is needed, got start={int(space.start)}")
    return int(space.n)


def _start_distribution(env: Any, n_states: int, n_resets: int) -> np.ndarray:
    isd = getattr(env.unwrapped, "initial_state_distrib", None)
    if isd is not None:
        start = np.asarray(isd, np.float64).reshape(-1)
        if start.shape != (n_states,) or np.any(start < 0) or abs(start.sum() - 1.0) > mdp.PROB_ATOL:
            raise ValueError(f"env.unwrapped.initial_state_distrib: a distribution over the {n_states} states, "
                             f"got shape {list(start.shape)} summing to {start.sum():.6g}")
        return start
    counts = np.zeros(n_states)
    for seed in range(n_resets):
        obs, _ = env.reset(seed=seed)
        counts[int(obs)] += 1
    return counts / counts.sum()


def from_gymnasium(env: Any, state_features=None, *, absorbing: bool = True,
                   n_resets: int = N_RESETS) -> TabularMDP:
    """The transition model of a discrete gymnasium environment with a model ``env.unwrapped.P``, as the tabular
    MDP of jaxal (``jaxal.core.tabular.TabularMDP`` of host NumPy arrays; ``read_gymnasium`` gives the rewards
    and end flags too).

    Args:
      env: a gymnasium environment (wrappers allowed) with Discrete observation and action spaces, e.g.
        ``gymnasium.make("FrozenLake-v1", map_name="8x8", is_slippery=True)``.
      state_features: [S, dy] features y(s) of the states (gymnasium gives none); default none ([S, 0]: enough
        for ``jaxal.solve`` and ``jaxal.sample_trajectories``, ``jaxal.tabular_mdp(model, features)`` adds them).
      absorbing: make the states entered by a terminating transition absorbing (a self-loop of reward 0), the
        tabular form of an episode's end; False keeps the rows ``P`` gives them (FrozenLake's holes and goal are
        self-loops already, CliffWalking's goal and Taxi's drop-off states are not).
      n_resets: resets (seeds 0..n_resets-1) that estimate d_0 when the environment has no
        ``initial_state_distrib``.
    Returns:
      ``TabularMDP``: next_state int32 and prob float32 [S, A, B], state_features, initial float64 [S] (d_0),
      stay_action -1 (none).
    Raises:
      ValueError naming what is wrong: ``env`` (no ``P``), ``env.observation_space`` / ``env.action_space`` (not
      Discrete), ``env.unwrapped.P`` (a state or action missing, or probabilities that do not sum to 1),
      ``state_features`` (not one row per state).
    """
    model, _ = read_gymnasium(env, absorbing=absorbing, n_resets=n_resets)
    if state_features is None:
        return model
    features: Any = np.asarray(state_features, np.float32)
    if features.ndim != 2 or features.shape[0] != model.n_states:
        raise ValueError(f"state_features: expected [S, dy] with S = {model.n_states}, got shape "
                         f"{list(features.shape)}")
    return model._replace(state_features=features)


def read_gymnasium(env: Any, *, absorbing: bool = True, n_resets: int = N_RESETS) -> tuple[TabularMDP, Outcomes]:
    """``from_gymnasium``'s MDP (no state features) and the ``Outcomes`` of its transitions (rewards, end flags)."""
    table = getattr(getattr(env, "unwrapped", env), "P", None)
    if table is None:
        raise ValueError(f"env: {type(getattr(env, 'unwrapped', env)).__name__} has no transition model "
                         f"env.unwrapped.P (the toy-text environments have one: FrozenLake, CliffWalking, Taxi)")
    n_states = _discrete_size(env.observation_space, "env.observation_space")
    n_actions = _discrete_size(env.action_space, "env.action_space")
    rows = []
    for s in range(n_states):
        if s not in table:
            raise ValueError(f"env.unwrapped.P: no entry for state {s} of {n_states}")
        for a in range(n_actions):
            outcomes = table[s].get(a) if hasattr(table[s], "get") else None
            if not outcomes:
                raise ValueError(f"env.unwrapped.P: no outcomes for state {s}, action {a}")
            rows.append([(float(p), int(s2), float(r), bool(t)) for p, s2, r, t in outcomes])
    n_branches = max(len(r) for r in rows)
    shape = (n_states, n_actions, n_branches)
    next_state, prob = np.zeros(shape, np.int32), np.zeros(shape, np.float64)
    reward, done = np.zeros(shape, np.float32), np.zeros(shape, bool)
    for i, outcomes in enumerate(rows):
        s, a = divmod(i, n_actions)
        for b in range(n_branches):
            p, s2, r, t = outcomes[b] if b < len(outcomes) else (0.0, outcomes[0][1], 0.0, outcomes[0][3])
            next_state[s, a, b], prob[s, a, b], reward[s, a, b], done[s, a, b] = s2, p, r, t
    mdp.check_successor_lists(next_state, prob, "env.unwrapped.P")
    terminal = np.zeros(n_states, bool)
    terminal[next_state[done & (prob > 0)]] = True
    if absorbing:
        next_state[terminal] = np.arange(n_states, dtype=np.int32)[terminal, None, None]
        prob[terminal] = 0.0
        prob[terminal, :, 0] = 1.0
        reward[terminal] = 0.0
        done[terminal] = True
    start = _start_distribution(env, n_states, n_resets)
    host: list[Any] = [next_state, prob.astype(np.float32), np.zeros((n_states, 0), np.float32), start,
                       np.asarray(-1, np.int32)]  # host NumPy arrays in the fields of the one MDP type
    model = TabularMDP(*host)
    return model, Outcomes(reward, done, terminal)
