"""COPDAC-Q, compatible off-policy deterministic actor-critic with a Q critic (Silver et al. 2014, sec. 4.3).

Linear function approximation over features psi(s) [K] (docs/design.md 3.6):

* actor        mu(s) = clip(theta^T psi(s), -u_max, u_max)
* behaviour    a = clip(mu(s) + sigma_b * N(0, 1), -u_max, u_max), fixed sigma_b
* critic       Q(s, a) = (a - mu(s)) psi(s)^T w + v^T psi(s)   (compatible features, Silver et al. eq. 17-18)
* TD error     delta = r + gamma v^T psi(s') - Q(s, a), with v^T psi(s') = 0 at a terminal s'
* updates      theta += a_theta psi(s) (psi(s)^T w)           (projected, below)
               w     += a_w delta psi(s) (a - mu(s))
               v     += a_v delta psi(s)

All three updates read the weights before the step. The actor step is projected
(``DPGStatic.project_actor``): a step that pushes theta^T psi(s) further past the torque bound is dropped,
because the clipped actor's true gradient is zero out there and, without this, theta winds up, the actor
saturates and learns nothing even with a hand-made reward (seen in a prototype).

The kernels are generic over the environment (a ``DPGTask`` of pure functions) and written for ONE trial;
add trial or mapping axes with ``jax.vmap``. An episode is a ``lax.scan`` over ``max_steps`` steps with a
done mask; ``train_chunk`` scans over a chunk of episodes, so a caller can run jitted chunks in a Python loop
with progress. Hyperparameters that set shapes or loop lengths are Static (hashable; changing them
recompiles); learning rates, noise, discount and torque bound are a ``DPGHyper`` pytree of traced arrays
(changing them does not).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class DPGStatic:
    """Static settings of COPDAC-Q (they set loop lengths or the program's structure)."""

    max_steps: int = 500  # steps per episode at most
    project_actor: bool = True  # drop actor steps that push theta^T psi(s) further past the torque bound


class DPGHyper(NamedTuple):
    """Dynamic settings of COPDAC-Q, traced (batchable; changing them does not recompile)."""

    sigma_b: jax.Array  # [] sd of the behaviour policy's Gaussian noise
    a_theta: jax.Array  # [] actor step size
    a_w: jax.Array  # [] advantage (compatible) critic step size
    a_v: jax.Array  # [] value baseline step size
    gamma: jax.Array  # [] discount
    u_max: jax.Array  # [] torque bound


def default_hyper(
    sigma_b: float = 1.0,
    a_theta: float = 0.1,
    a_w: float = 3e-2,
    a_v: float = 3e-2,
    gamma: float = 0.98,
    u_max: float = 2.0,
) -> DPGHyper:
    """docs/design.md 3.6's defaults (for rewards normalised to max |r| = 1), as float32 arrays."""
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return DPGHyper(f(sigma_b), f(a_theta), f(a_w), f(a_v), f(gamma), f(u_max))


class DPGTask(NamedTuple):
    """The environment, as pure functions of a task-params pytree ``p`` (hashable: a static argument).

    Use module-level functions, so that two DPGTasks of the same functions compare equal and jit caches hold.
    """

    init_state: Callable[[Any, jax.Array], Any]  # (p, key) -> s_0
    step: Callable[[Any, Any, jax.Array], Any]  # (p, s, a []) -> s'
    psi: Callable[[Any, Any], jax.Array]  # (p, s) -> [K] features
    reward: Callable[[Any, Any], jax.Array]  # (p, s') -> [] reward of the next state
    terminal: Callable[[Any, Any], jax.Array]  # (p, s') -> [] bool, the episode ends at s'


class DPGWeights(NamedTuple):
    theta: jax.Array  # [K] actor
    w: jax.Array  # [K] advantage critic on the compatible features (a - mu(s)) psi(s)
    v: jax.Array  # [K] value baseline


class DPGCarry(NamedTuple):
    """Everything one trial threads through its chunks: the learned weights and the traced inputs they use."""

    weights: DPGWeights
    hyper: DPGHyper
    task_params: Any  # pytree read by the DPGTask functions (e.g. the reward's weights)


class GreedyEpisode(NamedTuple):
    steps: jax.Array  # [] int32, steps until the terminal state (max_steps if not reached)
    reached: jax.Array  # [] bool, whether a terminal state was reached


def init_carry(n_features: int, hyper: DPGHyper, task_params: Any, dtype=jnp.float32) -> DPGCarry:
    """Zero weights (mu = 0, Q = 0) for features of size ``n_features``."""
    zeros = jnp.zeros((n_features,), dtype)
    return DPGCarry(DPGWeights(zeros, zeros, zeros), hyper, task_params)


def actor(theta: jax.Array, psi_s: jax.Array, u_max: jax.Array) -> jax.Array:
    """mu(s) = clip(theta^T psi(s), -u_max, u_max)."""
    return jnp.clip(theta @ psi_s, -u_max, u_max)


def copdac_q_update(
    weights: DPGWeights,
    hyper: DPGHyper,
    psi_tm1: jax.Array,
    a_tm1: jax.Array,
    r_t: jax.Array,
    discount_t: jax.Array,
    psi_t: jax.Array,
    project_actor: bool = True,
) -> DPGWeights:
    """One COPDAC-Q update from a transition (s_tm1, a_tm1, r_t, s_t) (Silver et al. 2014, eq. 18-20).

    Args:
      psi_tm1: [K] features of s_{t-1}.
      a_tm1: [] action taken (behaviour policy).
      r_t: [] reward.
      discount_t: [] gamma, or 0 where s_t is terminal.
      psi_t: [K] features of s_t.
      project_actor: static; drop an actor step that pushes theta^T psi further past +-u_max.
    Returns:
      The updated weights.
    """
    theta, w, v = weights
    pre = theta @ psi_tm1
    mu = jnp.clip(pre, -hyper.u_max, hyper.u_max)
    adv_grad = psi_tm1 @ w  # grad_a Q(s, a) = psi(s)^T w
    q = (a_tm1 - mu) * adv_grad + v @ psi_tm1
    delta = r_t + discount_t * (v @ psi_t) - q
    # psi^T (a_theta psi adv_grad) has the sign of adv_grad, so that sign says which way theta^T psi moves.
    actor_step = hyper.a_theta * adv_grad
    if project_actor:
        outward = ((pre >= hyper.u_max) & (adv_grad > 0)) | ((pre <= -hyper.u_max) & (adv_grad < 0))
        actor_step = jnp.where(outward, 0.0, actor_step)
    return DPGWeights(
        theta + actor_step * psi_tm1,
        w + hyper.a_w * delta * (a_tm1 - mu) * psi_tm1,
        v + hyper.a_v * delta * psi_tm1,
    )


def _where_tree(cond, x, y):
    return jax.tree.map(lambda a, b: jnp.where(cond, a, b), x, y)


def episode(task: DPGTask, static: DPGStatic, carry: DPGCarry, key: jax.Array) -> tuple[DPGCarry, jax.Array]:
    """One learning episode of at most ``static.max_steps`` steps under the behaviour policy.

    Returns:
      (carry with updated weights, [] int32 steps taken; max_steps if no terminal state was reached).
    """
    hyper, p = carry.hyper, carry.task_params
    k_init, k_noise = jax.random.split(key)
    noise = jax.random.normal(k_noise, (static.max_steps,), jnp.float32)  # float32 draws: the same numbers under x64
    noise = noise.astype(jax.dtypes.canonicalize_dtype(jnp.float64))
    s0 = task.init_state(p, k_init)

    def body(c, eps_t):
        s, psi_s, weights, done = c
        mu = actor(weights.theta, psi_s, hyper.u_max)
        a = jnp.clip(mu + hyper.sigma_b * eps_t, -hyper.u_max, hyper.u_max)
        s_next = task.step(p, s, a)
        psi_next = task.psi(p, s_next)
        r = task.reward(p, s_next)
        terminal = task.terminal(p, s_next)
        discount = jnp.where(terminal, 0.0, hyper.gamma)
        new_weights = copdac_q_update(weights, hyper, psi_s, a, r, discount, psi_next, static.project_actor)
        # After the episode's end the state and weights are frozen; the remaining steps are padding.
        weights = _where_tree(done, weights, new_weights)
        s_next, psi_next = _where_tree(done, (s, psi_s), (s_next, psi_next))
        return (s_next, psi_next, weights, done | terminal), ~done

    init = (s0, task.psi(p, s0), carry.weights, jnp.zeros((), bool))
    (_, _, weights, _), live = jax.lax.scan(body, init, noise)
    return carry._replace(weights=weights), jnp.sum(live, dtype=jnp.int32)


def train_chunk(
    task: DPGTask, static: DPGStatic, carry: DPGCarry, key: jax.Array, n_episodes: int
) -> tuple[DPGCarry, jax.Array]:
    """Run ``n_episodes`` learning episodes (a ``lax.scan`` over episodes) for one trial.

    ``task``, ``static`` and ``n_episodes`` are static: jit with
    ``jax.jit(train_chunk, static_argnums=(0, 1, 4))``, or close over them with ``functools.partial``, then
    call the chunk in a Python loop (for progress); add trial/mapping axes to ``carry`` and ``key`` with vmap.

    Returns:
      (new carry, steps [n_episodes] int32 per episode).
    """
    keys = jax.random.split(key, n_episodes)
    return jax.lax.scan(lambda c, k: episode(task, static, c, k), carry, keys)


def greedy_episode_length(task: DPGTask, static: DPGStatic, carry: DPGCarry, key: jax.Array) -> GreedyEpisode:
    """Steps the deterministic policy mu(s) needs to reach a terminal state, at most ``static.max_steps``.

    ``key`` only feeds ``task.init_state`` (the pendulum's start is deterministic).
    """
    hyper, p, theta = carry.hyper, carry.task_params, carry.weights.theta

    def body(c, _):
        s, done = c
        s_next = task.step(p, s, actor(theta, task.psi(p, s), hyper.u_max))
        s_next = _where_tree(done, s, s_next)
        return (s_next, done | task.terminal(p, s_next)), ~done

    (_, reached), live = jax.lax.scan(
        body, (task.init_state(p, key), jnp.zeros((), bool)), None, length=static.max_steps
    )
    return GreedyEpisode(jnp.sum(live, dtype=jnp.int32), reached)
