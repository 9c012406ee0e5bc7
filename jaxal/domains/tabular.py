"""What the tabular domains share (grid3d2d, linkarms; docs/design.md 3.4): deterministic MDPs given as next-state
tables, whose demonstrations, REIRL samples and baselines are walks from uniform random start states.

* ``optimal_masks``: the optimal actions (and values) for reward 1 at each goal, the experts' and the Optimal
  baseline's policies (uniform tie-breaking);
* ``demonstration_functions``: a ``Domain``'s ``expert_demos``, ``agent_demos``, ``reirl_samples`` and
  ``trajectory_features`` from the domain's tables (``TabularTables``);
* ``greedy_solution``: forward RL on R_hat (value iteration and the greedy policy, Algorithm 1 line 6).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxal.core import mdp, reirl


class TabularTables(NamedTuple):
    """The arrays of a tabular domain that its demonstrations and samples use (views into its params)."""

    expert_next: jax.Array  # [S_expert, A_expert] int32 next-state table
    expert_features: jax.Array  # [S_expert, dx] expert features of each state
    expert_opt_mask: jax.Array  # [C, S_expert, A_expert] bool optimal expert actions per condition
    agent_next: jax.Array  # [S_agent, A_agent] int32
    agent_opt_mask: jax.Array  # [C, S_agent, A_agent] bool optimal agent actions (the Optimal baseline)
    psi_table: jax.Array  # [S_agent, K] reward features of every agent state (unused for onehot)


@functools.partial(jax.jit, static_argnames=("n_sweeps",))
def optimal_masks(next_state: jax.Array, goals: jax.Array, gamma: jax.Array, n_sweeps: int):
    """Optimal actions (within ``mdp.TIE_RTOL``) and values for reward 1 at each goal state.

    Args:
      next_state: [S, A] int32; goals: [G] int32 goal states, -1 where a condition has none (then every action
        is allowed and V = 0); gamma: [] discount; n_sweeps: static value-iteration sweeps.
    Returns:
      (mask [G, S, A] bool, V [G, S]).
    """
    n_states = next_state.shape[0]

    def one(g):
        reward = jax.nn.one_hot(g, n_states)
        V, _ = mdp.value_iteration(next_state, reward, gamma, n_sweeps)
        mask = mdp.near_optimal_actions(mdp.bellman_q(next_state, reward, V, gamma))
        return jnp.where(g >= 0, mask, True), V

    return jax.lax.map(one, goals)


def uniform_start_walks(key: jax.Array, next_state: jax.Array, mask: jax.Array, n: int, horizon: int) -> jax.Array:
    """n trajectories [n, horizon] of states from uniform random starts, uniform among the allowed actions ``mask``
    [S, A] of each state."""
    k_start, k_walk = jax.random.split(key)
    starts = jax.random.randint(k_start, (n,), 0, next_state.shape[0], jnp.int32)
    return mdp.sample_trajectories(k_walk, next_state, mask, starts, horizon)


def visit_features(obs: jax.Array, n_states: int, gamma: jax.Array, kind: str, psi_table: jax.Array,
                   implicit: bool = False):
    """Discounted reward-feature counts of state trajectories obs [M, H]: the visit counts (one-hot features;
    implicit ``reirl.VisitCounts`` with ``implicit``) or the counts times the feature table -> [M, K]."""
    if kind == "onehot" and implicit:
        discount = gamma ** jnp.arange(obs.shape[1], dtype=jnp.result_type(gamma, jnp.float32))
        return reirl.VisitCounts(obs, discount)
    counts = mdp.discounted_visit_counts(obs, n_states, gamma)
    return counts if kind == "onehot" else counts @ psi_table


def demonstration_functions(
    tables: Callable[[Any], TabularTables],
    *,
    n_demos: int,
    horizon: int,
    n_samples: int,
    kind: str,
    implicit: bool = False,
) -> dict:
    """A tabular ``Domain``'s ``expert_demos``, ``agent_demos``, ``reirl_samples`` and ``trajectory_features``.

    Expert demonstrations follow the optimal expert policy of condition c (uniform tie-breaking) from uniform
    starts; the agent-space baselines follow the optimal agent policy (``optimal``) or the uniform random policy
    (``random``); REIRL's samples are uniform random walks (docs/design.md 3.3). All are ``horizon`` states long.

    Args:
      tables: params -> ``TabularTables`` (where the domain keeps its arrays).
      n_demos, horizon, n_samples: static sizes; kind: the reward features psi; implicit: REIRL's and the
        baselines' features as implicit one-hot visit counts.
    Returns:
      dict of the four ``Domain`` fields.
    """

    def expert_demos(p, key, c):
        t = tables(p)
        return t.expert_features[uniform_start_walks(key, t.expert_next, t.expert_opt_mask[c], n_demos, horizon)]

    def agent_demos(p, key, c, kind_: str):
        t = tables(p)
        mask = t.agent_opt_mask[c] if kind_ == "optimal" else jnp.ones_like(t.agent_opt_mask[c])
        return uniform_start_walks(key, t.agent_next, mask, n_demos, horizon)

    def reirl_samples(p, key):
        t = tables(p)
        return uniform_start_walks(key, t.agent_next, jnp.ones(t.agent_next.shape, bool), n_samples, horizon)

    def trajectory_features(p, obs, gamma):
        t = tables(p)
        return visit_features(obs, t.agent_next.shape[0], gamma, kind, t.psi_table, implicit)

    return dict(expert_demos=expert_demos, agent_demos=agent_demos, reirl_samples=reirl_samples,
                trajectory_features=trajectory_features)


def greedy_solution(next_state: jax.Array, reward: jax.Array, gamma: jax.Array, n_sweeps: int, tol: float,
                    stay: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Forward RL on a state reward (Algorithm 1, line 6): value iteration until converged, then the greedy
    policy with ties to the stay action (docs/design.md 3.4).

    Returns:
      (policy int32 [S], value iteration's last residual [], sweeps used []).
    """
    V, residual, vi_sweeps = mdp.solve_values(next_state, reward, gamma, n_sweeps, tol)
    policy = mdp.greedy_policy(mdp.bellman_q(next_state, reward, V, gamma), stay)
    return policy, residual, vi_sweeps
