"""Deterministic tabular MDPs as next-state tables (docs/design.md 3.4).

An MDP is ``next_state: int32[S, A]`` (sparse by construction; never a dense S x A x S tensor) with a reward
on states received in the current state: V(s) = R(s) + gamma max_a V(next_state[s, a]). Value iteration runs
until converged (a while loop; vmapped, until the slowest member has); the other loops have fixed trip counts.
"""

from __future__ import annotations

import functools
import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

# Actions whose value is within this relative tolerance of the best are ties (float32 values).
TIE_RTOL = 1e-5


def grid_next_state(shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, int]:
    """Next-state table of a d-dimensional grid with moves {-1, 0, 1}^d clipped at the border (sec. IV-A).

    States are in C order over ``shape``; actions in ``itertools.product([-1, 0, 1], repeat=d)`` order.

    Returns:
      (next_state int32[S, 3^d], coords int32[S, d] zero-based, stay_action index).
    """
    coords = np.stack(np.unravel_index(np.arange(int(np.prod(shape))), shape), axis=1)
    moves = np.array(list(itertools.product([-1, 0, 1], repeat=len(shape))))
    dest = np.clip(coords[:, None, :] + moves[None, :, :], 0, np.asarray(shape) - 1)
    next_state = np.ravel_multi_index(tuple(np.moveaxis(dest, -1, 0)), shape).astype(np.int32)
    stay = int(np.flatnonzero(np.all(moves == 0, axis=1))[0])
    return next_state, coords.astype(np.int32), stay


def bellman_q(next_state: jax.Array, reward: jax.Array, V: jax.Array, gamma: jax.Array) -> jax.Array:
    """Q(s, a) = R(s) + gamma V(next_state[s, a]) -> [S, A]."""
    return reward[:, None] + gamma * V[next_state]


# Default relative tolerance of value iteration (vi.tol): stop at max|V_n - V_(n-1)| <= tol max|V_n|.
VI_TOL = 1e-6


class VIResult(NamedTuple):
    """Value iteration's outcome for one reward."""

    values: jax.Array  # [S] V after the sweeps used
    residual: jax.Array  # [] max |V_n - V_(n-1)| of the last sweep
    sweeps: jax.Array  # [] int32 sweeps used


def value_iteration(
    next_state: jax.Array, reward: jax.Array, gamma: jax.Array, n_sweeps: int, tol: float = 0.0
) -> tuple[jax.Array, jax.Array]:
    """(V, residual) of ``solve_values``: value iteration until converged, at most ``n_sweeps`` sweeps."""
    out = solve_values(next_state, reward, gamma, n_sweeps, tol)
    return out.values, out.residual


def solve_values(next_state: jax.Array, reward: jax.Array, gamma: jax.Array, n_sweeps: int,
                 tol: float = VI_TOL) -> VIResult:
    """Value iteration V <- max_a R + gamma V[next] from V = 0 until converged (classical VI, sec. III-D).

    Stops at the first sweep whose residual max|V_n - V_(n-1)| is at most ``tol`` max|V_n| (then
    |V_n - V*| <= gamma / (1 - gamma) times the residual), or after ``n_sweeps`` sweeps (the cap). tol = 0 stops
    only at an exact fixed point, where more sweeps change nothing: the fixed-count answer.

    Written for one reward; under ``jax.vmap`` over rewards (the experiment's methods, conditions and
    repetitions) a batching rule runs all of them with the values laid out [S, B], so each gather along the
    next-state table moves B contiguous values instead of one scattered value per batch member; a column that
    has stopped is frozen, so every member gets the values it gets alone.

    Args:
      next_state: int32[S, A]; reward: [S]; gamma: []; n_sweeps: static cap; tol: static relative tolerance.
    Returns:
      VIResult.
    """
    return _value_iteration_fn(int(n_sweeps), float(tol))(next_state, reward, gamma)


def _value_iteration_columns(next_state, reward_cols, gamma_row, n_sweeps, tol):
    """Value iteration for B rewards at once: reward_cols [S, B], gamma_row [B] -> VIResult of [S, B], [B], [B]."""

    # A running maximum over actions: each step gathers whole rows V[next_state[:, a]] ([S, B]) and no
    # [S, A, B] intermediate is formed. The single-reward case runs the same code (B = 1): the same rounding.
    columns = [next_state[:, a] for a in range(next_state.shape[1])]
    n_cols = reward_cols.shape[1]

    def sweep(carry):
        V, _, sweeps, done = carry
        best = V[columns[0]]
        for col in columns[1:]:
            best = jnp.maximum(best, V[col])
        V_new = reward_cols + gamma_row[None, :] * best
        residual = jnp.max(jnp.abs(V_new - V), axis=0)
        stop = (residual <= tol * jnp.max(jnp.abs(V_new), axis=0)) | (sweeps + 1 >= n_sweeps)
        keep = done[None, :]
        return (jnp.where(keep, V, V_new), jnp.where(done, carry[1], residual), sweeps + (~done).astype(jnp.int32),
                done | stop)

    init = (jnp.zeros_like(reward_cols), jnp.full((n_cols,), jnp.inf, reward_cols.dtype),
            jnp.zeros((n_cols,), jnp.int32), jnp.zeros((n_cols,), bool))
    V, residual, sweeps, _ = jax.lax.while_loop(lambda c: ~jnp.all(c[3]), sweep, init)
    return VIResult(V, residual, sweeps)


@functools.cache
def _value_iteration_fn(n_sweeps: int, tol: float):
    def single(next_state, reward, gamma):
        out = _value_iteration_columns(next_state, reward[:, None], jnp.asarray(gamma, reward.dtype)[None],
                                       n_sweeps, tol)
        return VIResult(out.values[:, 0], out.residual[0], out.sweeps[0])

    @jax.custom_batching.custom_vmap
    def vi(next_state, reward, gamma):
        return single(next_state, reward, gamma)

    @vi.def_vmap
    def vi_batched(axis_size, in_batched, next_state, reward, gamma):
        table_batched, reward_batched, gamma_batched = in_batched
        if table_batched:  # one table per batch member: no shared layout to exploit
            axes = tuple(0 if b else None for b in in_batched)
            return jax.vmap(single, in_axes=axes)(next_state, reward, gamma), VIResult(True, True, True)
        rewards = reward if reward_batched else jnp.broadcast_to(reward, (axis_size,) + reward.shape)
        gammas = gamma if gamma_batched else jnp.broadcast_to(gamma, (axis_size,))
        out = _value_iteration_columns(next_state, rewards.T, gammas.astype(rewards.dtype), n_sweeps, tol)
        return VIResult(out.values.T, out.residual, out.sweeps), VIResult(True, True, True)

    return vi


def near_optimal_actions(Q: jax.Array, rtol: float = TIE_RTOL) -> jax.Array:
    """Mask [S, A] of the actions within a relative tolerance of the best action's value."""
    best = jnp.max(Q, axis=1, keepdims=True)
    return Q >= best - rtol * jnp.maximum(jnp.abs(best), 1e-30)


def greedy_policy(Q: jax.Array, stay_action: int, rtol: float = TIE_RTOL) -> jax.Array:
    """Deterministic greedy policy int32[S]: the stay action wins ties, then the lowest index (docs/design.md 3.4).

    Letting "stay" win keeps an agent still under a constant reward instead of wandering (or an arm spinning).
    """
    ties = near_optimal_actions(Q, rtol)
    first = jnp.argmax(ties, axis=1)
    return jnp.where(ties[:, stay_action], stay_action, first).astype(jnp.int32)


def policy_successor(next_state: jax.Array, policy: jax.Array) -> jax.Array:
    """s -> next_state[s, policy[s]], int32[S]."""
    return jnp.take_along_axis(next_state, policy[:, None], axis=1)[:, 0]


def evaluate_policy(
    next_state: jax.Array, policy: jax.Array, reward: jax.Array, gamma: jax.Array, n_doublings: int = 12
) -> jax.Array:
    """V^pi of a deterministic policy by pointer doubling: V = sum_{t < 2^n} gamma^t R(s_t) (exact to float).

    Doubling composes the successor map with itself, so 2^12 = 4096 steps cost 12 gathers; the neglected tail
    gamma^4096 / (1 - gamma) max|R| is ~1e-34 at gamma = 0.98.
    """
    succ = policy_successor(next_state, policy)

    def double(carry, _):
        value, succ_k, discount_k = carry
        value = value + discount_k * value[succ_k]
        return (value, succ_k[succ_k], discount_k * discount_k), None

    (value, _, _), _ = jax.lax.scan(double, (reward, succ, gamma), None, length=n_doublings)
    return value


def rollout(successor: jax.Array, start: jax.Array, n_steps: int) -> jax.Array:
    """The state reached after ``n_steps`` steps of a deterministic successor map from ``start``."""

    def step(s, _):
        return successor[s], None

    final, _ = jax.lax.scan(step, jnp.asarray(start, successor.dtype), None, length=n_steps)  # int64 under x64
    return final


def sample_trajectories(
    key: jax.Array, next_state: jax.Array, action_mask: jax.Array, starts: jax.Array, horizon: int
) -> jax.Array:
    """Trajectories int32[M, H] choosing uniformly among the allowed actions of each state.

    ``action_mask`` [S, A] says which actions may be taken: all True for a uniform random policy,
    ``near_optimal_actions(Q)`` for an optimal policy with uniform tie-breaking. Row m starts at starts[m]
    (t = 0 is the start state; H states per trajectory).
    """
    logits = jnp.where(action_mask, 0.0, -jnp.inf).astype(jnp.float32)  # float32: the same draws under x64

    def step(states, k):
        actions = jax.random.categorical(k, logits[states])
        nxt = next_state[states, actions]
        return nxt, states

    keys = jax.random.split(key, horizon)
    _, traj = jax.lax.scan(step, jnp.asarray(starts, next_state.dtype), keys)  # int64 starts under x64
    return traj.T.astype(jnp.int32)


def discounted_visit_counts(traj: jax.Array, n_states: int, gamma: jax.Array) -> jax.Array:
    """Discounted state-visit counts sum_t gamma^t [s_{m,t} = s] of trajectories int32[M, H] -> [M, S].

    These are the one-hot feature counts of sec. II; a scatter-add avoids materialising [M, H, S].
    """
    n_traj, horizon = traj.shape
    discount = gamma ** jnp.arange(horizon, dtype=jnp.result_type(gamma, jnp.float32))
    rows = jnp.broadcast_to(jnp.arange(n_traj)[:, None], traj.shape)
    counts = jnp.zeros((n_traj, n_states), discount.dtype)
    return counts.at[rows, traj].add(jnp.broadcast_to(discount, traj.shape))
