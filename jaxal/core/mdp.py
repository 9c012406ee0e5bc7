"""Tabular MDPs as successor tables (docs/design.md 3.4): deterministic next-state tables, and stochastic ones as
successor lists with probabilities.

A deterministic MDP is ``next_state: int32[S, A]`` (sparse by construction; never a dense S x A x S tensor) with a
reward on states received in the current state: V(s) = R(s) + gamma max_a V(next_state[s, a]). Value iteration
runs until converged (a while loop; vmapped, until the slowest member has); the other loops have fixed trip counts.

A stochastic MDP is ``next_state: int32[S, A, B]`` with ``prob: [S, A, B]``: from s under a, branch b leads to
next_state[s, a, b] with probability prob[s, a, b] (B branches, zero-probability padding where a pair has fewer):
V(s) = R(s) + gamma max_a sum_b prob[s, a, b] V(next_state[s, a, b]). ``successor_lists`` converts a dense
P[s, a, s'] to it; ``as_stochastic`` writes a deterministic table as B = 1, prob = 1, on which every stochastic
function gives the deterministic one's results to the bit (tests/test_stochastic_mdp.py). The deterministic
functions stay the fast path for [S, A] tables.

These are the kernels on bare arrays; the MDP type that holds the tables (successor lists, B = 1 when
deterministic) with its walks and its solve stage is ``jaxal.core.tabular.TabularMDP``, which picks the
deterministic kernels here for B = 1.
"""

from __future__ import annotations

import functools
import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxal.core.vi_config import VIConfig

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
VI_TOL = VIConfig.tol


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


def greedy_policy(Q: jax.Array, stay_action: int | jax.Array, rtol: float = TIE_RTOL) -> jax.Array:
    """Deterministic greedy policy int32[S]: the stay action wins ties, then the lowest index (docs/design.md 3.4).

    ``stay_action`` = -1 (a static int): the MDP has no stay action, the lowest tied index wins.

    Letting "stay" win keeps an agent still under a constant reward instead of wandering (or an arm spinning).
    """
    ties = near_optimal_actions(Q, rtol)
    first = jnp.argmax(ties, axis=1)
    if isinstance(stay_action, int) and stay_action < 0:  # no stay action (gymnasium's FrozenLake): lowest index
        return first.astype(jnp.int32)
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


# ---------------------------------------------------------------------------------------------------------
# Stochastic MDPs: successor lists next_state [S, A, B] with probabilities prob [S, A, B]

# Rows of a transition model whose probabilities sum to 1 within this (float32 models, sums of thirds).
PROB_ATOL = 1e-5


def check_successor_lists(next_state, prob, name: str = "prob", atol: float = PROB_ATOL) -> None:
    """Raise ValueError (naming ``name``) unless next_state int[S, A, B] and prob [S, A, B] are a transition model:
    the same 3-D shape, successors in 0..S-1, probabilities >= 0 whose rows (s, a) sum to 1 within ``atol``."""
    ns, p = np.asarray(next_state), np.asarray(prob, np.float64)
    if ns.ndim != 3 or p.shape != ns.shape:
        raise ValueError(f"{name}: next_state and prob must both be [S, A, B], got {list(ns.shape)} and "
                         f"{list(p.shape)}")
    n_states = ns.shape[0]
    if ns.size and (ns.min() < 0 or ns.max() >= n_states):
        raise ValueError(f"{name}: successor states must lie in 0..{n_states - 1}, got {int(ns.min())}.."
                         f"{int(ns.max())}")
    if not np.all(np.isfinite(p)) or np.any(p < 0):
        raise ValueError(f"{name}: probabilities must be finite and >= 0")
    sums = p.sum(axis=-1)
    bad = np.argwhere(np.abs(sums - 1.0) > atol)
    if bad.size:
        s, a = (int(v) for v in bad[0])
        raise ValueError(f"{name}: the probabilities of state {s}, action {a} sum to {sums[s, a]:.6g}, not 1 "
                         f"({len(bad)} such rows)")


def successor_lists(P, atol: float = PROB_ATOL, dtype=np.float32) -> tuple[np.ndarray, np.ndarray]:
    """A dense transition tensor P[s, a, s'] as successor lists (next_state int32[S, A, B], prob [S, A, B] of
    ``dtype``).

    B is the most successors any (s, a) has; a pair with fewer is padded with its first successor at probability
    0 (a branch that is never drawn and adds 0 to every expectation). Raises ValueError (naming ``P``) unless P is
    [S, A, S] with rows summing to 1.
    """
    P = np.asarray(P, np.float64)
    if P.ndim != 3 or P.shape[2] != P.shape[0]:
        raise ValueError(f"P: a dense transition tensor [S, A, S], got shape {list(P.shape)}")
    if not np.all(np.isfinite(P)) or np.any(P < 0):
        raise ValueError("P: probabilities must be finite and >= 0")
    nonzero = P > 0
    n_branches = max(int(nonzero.sum(axis=-1).max(initial=0)), 1)
    # Successors in increasing order first: a stable sort of "is zero" keeps the nonzero ones in index order.
    order = np.argsort(~nonzero, axis=-1, kind="stable")[..., :n_branches]
    prob = np.take_along_axis(P, order, axis=-1)
    next_state = np.where(prob > 0, order, order[..., :1]).astype(np.int32)
    check_successor_lists(next_state, prob, "P", atol)
    return next_state, prob.astype(dtype)


def dense_transitions(next_state, prob) -> np.ndarray:
    """The dense P[s, a, s'] of successor lists (repeated successors add up) -> float64[S, A, S]."""
    ns, p = np.asarray(next_state), np.asarray(prob, np.float64)
    S, A, _ = ns.shape
    P = np.zeros((S, A, S))
    np.add.at(P, (np.arange(S)[:, None, None], np.arange(A)[None, :, None], ns), p)
    return P


def as_stochastic(next_state: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A deterministic next-state table [S, A] as successor lists: ([S, A, 1], prob 1)."""
    next_state = jnp.asarray(next_state)
    return next_state[..., None], jnp.ones(next_state.shape + (1,), jnp.result_type(float))


def expected_next_values(next_state: jax.Array, prob: jax.Array, V: jax.Array) -> jax.Array:
    """E[V(s') | s, a] = sum_b prob[s, a, b] V(next_state[s, a, b]) -> [S, A] (V[next] itself when B = 1)."""
    return jnp.sum(prob.astype(V.dtype) * V[next_state], axis=-1)


def bellman_q_stochastic(next_state: jax.Array, prob: jax.Array, reward: jax.Array, V: jax.Array,
                         gamma: jax.Array) -> jax.Array:
    """Q(s, a) = R(s) + gamma sum_b prob[s, a, b] V(next_state[s, a, b]) -> [S, A] (``bellman_q`` when B = 1)."""
    return reward[:, None] + gamma * expected_next_values(next_state, prob, V)


def solve_values_stochastic(next_state: jax.Array, prob: jax.Array, reward: jax.Array, gamma: jax.Array,
                            n_sweeps: int, tol: float = VI_TOL) -> VIResult:
    """Value iteration V <- R + gamma max_a E[V(s') | s, a] from V = 0 until converged (sec. III-D, stochastic).

    The stopping rule of ``solve_values``: the first sweep whose residual max|V_n - V_(n-1)| is at most ``tol``
    max|V_n|, or ``n_sweeps`` sweeps. Written for one reward; under ``jax.vmap`` the while loop runs until the
    slowest member has stopped and freezes the others, so each member gets the values it gets alone. On
    ``as_stochastic(table)`` every sweep is the deterministic sweep to the bit (a sum over one branch of 1 x V).

    Args:
      next_state: int32[S, A, B]; prob: [S, A, B]; reward: [S]; gamma: []; n_sweeps: static cap; tol: static
        relative tolerance.
    Returns:
      VIResult.
    """
    gamma = jnp.asarray(gamma, reward.dtype)

    def sweep(carry):
        V, _, sweeps, _ = carry
        V_new = reward + gamma * jnp.max(expected_next_values(next_state, prob, V), axis=1)
        residual = jnp.max(jnp.abs(V_new - V))
        stop = (residual <= tol * jnp.max(jnp.abs(V_new))) | (sweeps + 1 >= n_sweeps)
        return V_new, residual, sweeps + 1, stop

    init = (jnp.zeros_like(reward), jnp.asarray(jnp.inf, reward.dtype), jnp.zeros((), jnp.int32),
            jnp.zeros((), bool))
    V, residual, sweeps, _ = jax.lax.while_loop(lambda c: ~c[3], sweep, init)
    return VIResult(V, residual, sweeps)


def value_iteration_stochastic(next_state: jax.Array, prob: jax.Array, reward: jax.Array, gamma: jax.Array,
                               n_sweeps: int, tol: float = 0.0) -> tuple[jax.Array, jax.Array]:
    """(V, residual) of ``solve_values_stochastic`` (tol = 0: the fixed count, as ``value_iteration``)."""
    out = solve_values_stochastic(next_state, prob, reward, gamma, n_sweeps, tol)
    return out.values, out.residual


def policy_branches(next_state: jax.Array, prob: jax.Array, policy: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The successor lists of a deterministic policy: (next_state[s, policy[s]] [S, B], prob[s, policy[s]] [S, B])."""
    return next_state[jnp.arange(next_state.shape[0]), policy], prob[jnp.arange(prob.shape[0]), policy]


def policy_matrix(next_state: jax.Array, prob: jax.Array, policy: jax.Array, dtype=None) -> jax.Array:
    """The dense transition matrix P_pi[s, s'] of a deterministic policy -> [S, S] (repeated successors add up)."""
    succ, p = policy_branches(next_state, prob, policy)
    n_states = next_state.shape[0]
    rows = jnp.broadcast_to(jnp.arange(n_states)[:, None], succ.shape)
    dtype = dtype or jnp.result_type(prob, jnp.float32)
    return jnp.zeros((n_states, n_states), dtype).at[rows, succ].add(p.astype(dtype))


def evaluate_policy_stochastic(next_state: jax.Array, prob: jax.Array, policy: jax.Array, reward: jax.Array,
                               gamma: jax.Array, n_doublings: int = 12) -> jax.Array:
    """V^pi of a deterministic policy in a stochastic MDP by doubling: V = sum_{t < 2^n} gamma^t P_pi^t R.

    ``evaluate_policy``'s doubling with the dense [S, S] matrix P_pi in place of the successor map: each of the n
    steps adds gamma^(2^k) P_pi^(2^k) V and squares P_pi (O(S^3) each; tabular sizes). The tail is the
    deterministic one's (~1e-34 at gamma = 0.98, n = 12). With one branch of probability 1, P_pi^(2^k) is a 0/1
    matrix with one 1 a row, so every product is a gather: the deterministic values to the bit.
    """
    P = policy_matrix(next_state, prob, policy, reward.dtype)
    hi = jax.lax.Precision.HIGHEST  # no reduced-precision matmuls (TF32 on a GPU): these are the values

    def double(carry, _):
        value, P_k, discount_k = carry
        value = value + discount_k * jnp.dot(P_k, value, precision=hi)
        return (value, jnp.dot(P_k, P_k, precision=hi), discount_k * discount_k), None

    (value, _, _), _ = jax.lax.scan(double, (reward, P, jnp.asarray(gamma, reward.dtype)), None, length=n_doublings)
    return value


def sample_trajectories_stochastic(
    key: jax.Array, next_state: jax.Array, prob: jax.Array, action_mask: jax.Array, starts: jax.Array, horizon: int
) -> jax.Array:
    """Trajectories int32[M, H] of a stochastic MDP, choosing uniformly among the allowed actions of each state.

    As ``sample_trajectories`` (the same action draws from the same key), then the branch is drawn from
    prob[s, a, :] with a key folded from the step's key; with one branch the trajectories are the deterministic
    sampler's.
    """
    logits = jnp.where(action_mask, 0.0, -jnp.inf).astype(jnp.float32)  # float32: the same draws under x64
    log_prob = jnp.log(prob.astype(jnp.float32))

    def step(states, k):
        actions = jax.random.categorical(k, logits[states])
        branch = jax.random.categorical(jax.random.fold_in(k, 1), log_prob[states, actions])
        return next_state[states, actions, branch], states

    keys = jax.random.split(key, horizon)
    _, traj = jax.lax.scan(step, jnp.asarray(starts, next_state.dtype), keys)
    return traj.T.astype(jnp.int32)


def state_distributions(next_state: jax.Array, prob: jax.Array, policy: jax.Array, start: jax.Array,
                        n_steps: int) -> jax.Array:
    """The distributions d_t(s) of s_t, t = 0..n_steps, under a deterministic policy from d_0 = ``start`` ->
    [n_steps + 1, S] (exact: d_(t+1)(s') = sum_s d_t(s) P_pi(s, s'), no sampling)."""
    succ, p = policy_branches(next_state, prob, policy)

    def step(d, _):
        d_next = jnp.zeros_like(d).at[succ].add(d[:, None] * p.astype(d.dtype))
        return d_next, d_next

    _, ds = jax.lax.scan(step, start, None, length=n_steps)
    return jnp.concatenate([start[None], ds])
