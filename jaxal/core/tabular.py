"""The tabular MDP (docs/design.md 3.4): ONE type for every tabular learner and expert in jaxal, with its walks,
its solve stage (Algorithm 1, line 6) and its visit features.

``TabularMDP`` holds successor lists ``next_state: int32[S, A, B]`` with their probabilities ``prob: [S, A, B]``
(branch b of (s, a) leads to next_state[s, a, b] with probability prob[s, a, b]; padding branches have probability
0), the state features y(s) ``[S, dy]``, the start distribution d_0 ``[S]`` and the stay action (-1: none). A
deterministic MDP is B = 1 (prob 1). The functions here read B from the shape (static): B = 1 runs the
deterministic kernels of ``jaxal.core.mdp`` on ``next_state[..., 0]`` (their batched value-iteration layout, and
the numbers jaxal has always produced), B > 1 the stochastic ones. The API (``jaxal.tabular_mdp``), gymnasium
(``jaxal.from_gymnasium``), MCE IRL's model and the tabular domains all hold this type.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxal.core import mdp, reirl


class TabularMDP(NamedTuple):
    """A tabular MDP as successor lists (deterministic: B = 1).

    Fields:
      next_state: int32[S, A, B] successors (a move into a wall: stay).
      prob: [S, A, B] their probabilities (each row (s, a) sums to 1; ones when B = 1).
      state_features: [S, dy] the features y(s) of each state ([S, 0] where none are known, e.g. as gymnasium
        gives a model).
      initial: [S] the start distribution d_0.
      stay_action: int32 [] the action that stays put, which wins ties in the greedy policy; -1 if none (then the
        lowest tied index wins).
    """

    next_state: jax.Array  # host NumPy arrays where the MDP was read on the host (``jaxal.from_gymnasium``)
    prob: jax.Array
    state_features: jax.Array
    initial: jax.Array
    stay_action: jax.Array

    @property
    def n_states(self) -> int:
        return self.next_state.shape[0]

    @property
    def n_actions(self) -> int:
        return self.next_state.shape[1]

    @property
    def deterministic(self) -> bool:
        """One successor per (s, a) (static: read from the shape)."""
        return self.next_state.shape[2] == 1

    @property
    def table(self) -> jax.Array:
        """The next-state table int32[S, A] of a deterministic MDP (B = 1)."""
        if not self.deterministic:
            raise ValueError(f"next_state: a deterministic MDP has one successor per (s, a), got "
                             f"B = {self.next_state.shape[2]}")
        return self.next_state[..., 0]


def deterministic(next_state, state_features=None, initial=None, stay_action: int = -1,
                  dtype=jnp.float32) -> TabularMDP:
    """A next-state table int32[S, A] as a ``TabularMDP`` (B = 1, prob 1 of ``dtype``); ``initial`` uniform (1/S)
    by default, ``state_features`` [S, 0] by default."""
    next_state = jnp.asarray(next_state, jnp.int32)
    n_states = next_state.shape[0]
    if initial is None:
        initial = jnp.full((n_states,), 1.0 / n_states, dtype)
    features = jnp.zeros((n_states, 0), dtype) if state_features is None else state_features
    return TabularMDP(next_state[:, :, None], jnp.ones(next_state.shape + (1,), dtype), features, initial,
                      jnp.asarray(stay_action, jnp.int32))


def absorbing_at(m: TabularMDP, ends: jax.Array) -> TabularMDP:
    """``m`` with the rows of the states ``ends`` [S] bool made self-loops of probability 1 (absorbing): the tabular
    form of an episode that ends there."""
    states = jnp.arange(m.n_states, dtype=m.next_state.dtype)
    stay = jnp.zeros_like(m.prob).at[..., 0].set(1.0)
    return m._replace(next_state=jnp.where(ends[:, None, None], states[:, None, None], m.next_state),
                      prob=jnp.where(ends[:, None, None], stay, m.prob))


# ---------------------------------------------------------------------------------------------------------
# Line 6 of Algorithm 1: value iteration and the greedy policy


class Solution(NamedTuple):
    """Forward RL's outcome for one state reward (Algorithm 1, line 6)."""

    values: jax.Array  # [S] V when value iteration stopped
    q: jax.Array  # [S, A] Q(s, a) = R(s) + gamma E[V(next state)]
    policy: jax.Array  # int32[S] greedy policy (stay wins ties, then the lowest index)
    residual: jax.Array  # [] max |V_n - V_(n-1)| of the last sweep
    sweeps: jax.Array  # [] int32 sweeps used


def optimal_q(m: TabularMDP, reward: jax.Array, gamma: jax.Array, n_sweeps: int,
              tol: float = mdp.VI_TOL) -> tuple[mdp.VIResult, jax.Array]:
    """Value iteration until converged (``mdp.solve_values`` or its stochastic form) and Q of its values."""
    if m.deterministic:
        out = mdp.solve_values(m.table, reward, gamma, n_sweeps, tol)
        return out, mdp.bellman_q(m.table, reward, out.values, gamma)
    out = mdp.solve_values_stochastic(m.next_state, m.prob, reward, gamma, n_sweeps, tol)
    return out, mdp.bellman_q_stochastic(m.next_state, m.prob, reward, out.values, gamma)


def greedy(q: jax.Array, stay_action) -> jax.Array:
    """``mdp.greedy_policy`` with the stay action as data: ties to ``stay_action``, or to the lowest index where it
    is -1 (a traced value gives the static one's policy)."""
    if isinstance(stay_action, int | np.integer):
        return mdp.greedy_policy(q, int(stay_action))
    stay = jnp.asarray(stay_action, jnp.int32)
    lowest = jnp.argmax(mdp.near_optimal_actions(q), axis=1).astype(jnp.int32)
    return jnp.where(stay >= 0, mdp.greedy_policy(q, jnp.maximum(stay, 0)), lowest)


def solve(m: TabularMDP, reward: jax.Array, gamma: jax.Array, n_sweeps: int, tol: float = mdp.VI_TOL) -> Solution:
    """Forward RL on a state reward (Algorithm 1, line 6): value iteration until converged (sec. III-D), then the
    deterministic greedy policy, ties to the stay action, then the lowest index (docs/design.md 3.4: a constant
    reward leaves the agent still). A stochastic MDP uses the expected next value sum_b prob V(next_state).

    Args:
      m: the MDP; reward: [S] received in each state; gamma: [] discount; n_sweeps: static cap; tol: static
        relative tolerance (``mdp.solve_values``).
    Returns:
      ``Solution``.
    """
    out, q = optimal_q(m, reward, gamma, n_sweeps, tol)
    return Solution(out.values, q, greedy(q, m.stay_action), out.residual, out.sweeps)


def optimal_masks(m: TabularMDP, rewards: jax.Array, gamma: jax.Array, n_sweeps: int) -> tuple[jax.Array, jax.Array]:
    """The optimal actions (within ``mdp.TIE_RTOL``: uniform tie-breaking) and values of each reward row
    ``rewards`` [G, S] (fixed-count value iteration, tol = 0) -> (mask [G, S, A] bool, V [G, S])."""

    def one(reward):
        out, q = optimal_q(m, reward, gamma, n_sweeps, 0.0)
        return mdp.near_optimal_actions(q), out.values

    return jax.lax.map(one, rewards)


# ---------------------------------------------------------------------------------------------------------
# Walks and their features


def walks(key: jax.Array, m: TabularMDP, mask: jax.Array, starts: jax.Array, horizon: int) -> jax.Array:
    """Trajectories int32[n, horizon] from ``starts`` [n], uniform among the allowed actions ``mask`` [S, A] of each
    state (``mdp.sample_trajectories``; with B > 1 the outcome is drawn after the action)."""
    if m.deterministic:
        return mdp.sample_trajectories(key, m.table, mask, starts, horizon)
    return mdp.sample_trajectories_stochastic(key, m.next_state, m.prob, mask, starts, horizon)


def start_walks(key: jax.Array, m: TabularMDP, mask: jax.Array, n: int, horizon: int,
                uniform: bool = False) -> jax.Array:
    """n walks (``walks``) from start states drawn from ``m.initial``, or with ``uniform`` uniformly over the states
    by ``jax.random.randint`` (the same distribution as a uniform d_0, other draws: the grid domains' own)."""
    k_start, k_walk = jax.random.split(key)
    if uniform:
        starts = jax.random.randint(k_start, (n,), 0, m.n_states, jnp.int32)
    else:
        starts = jax.random.categorical(k_start, jnp.log(m.initial), shape=(n,)).astype(jnp.int32)
    return walks(k_walk, m, mask, starts, horizon)


def all_actions(m: TabularMDP) -> jax.Array:
    """The mask [S, A] of a uniform random policy (every action allowed)."""
    return jnp.ones(m.next_state.shape[:2], bool)


def visit_features(traj: jax.Array, n_states: int, gamma: jax.Array, psi_table: jax.Array | None,
                   implicit: bool = False):
    """Discounted reward-feature counts sum_t gamma^t psi(s_t) of state trajectories [M, H] (sec. II) -> [M, K]:
    the visit counts (``psi_table`` None: one-hot features over the states; implicit ``reirl.VisitCounts`` with
    ``implicit``), or the counts times ``psi_table`` [S, K]."""
    if psi_table is None and implicit:
        discount = gamma ** jnp.arange(traj.shape[1], dtype=jnp.result_type(gamma, jnp.float32))
        return reirl.VisitCounts(traj, discount)
    counts = mdp.discounted_visit_counts(traj, n_states, gamma)
    return counts if psi_table is None else counts @ psi_table


def final_states(m: TabularMDP, policy: jax.Array, n_steps: int) -> jax.Array:
    """The state a deterministic MDP reaches from every state after ``n_steps`` steps of ``policy`` -> int32[S]."""
    return mdp.rollout(mdp.policy_successor(m.table, policy), jnp.arange(m.n_states), n_steps)
