"""Trajectories: the expert's demonstrations (mountain car) and REIRL's sampled trajectories (pendulum).

A trajectory array holds states at t = 0 (the start) .. H - 1; a trajectory that reaches its goal stays there
(goal absorbing, padded with its final state; docs/design.md 3.3).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxal.domains.mc2pendulum.config import DEMO_HORIZON, N_DEMOS, N_REIRL, REIRL_HORIZON
from jaxal.domains.mc2pendulum.dynamics import (
    MountainCarParams,
    MountainCarState,
    PendulumParams,
    PendulumState,
    _uniform,
    default_float,
    expert_action,
    mountain_car_at_goal,
    mountain_car_features,
    mountain_car_step,
    pendulum_features,
    pendulum_init_state,
    pendulum_step,
    pendulum_upright,
)
from jaxal.domains.mc2pendulum.lattices import MC2PendulumParams


class Trajectory(NamedTuple):
    """Features of one trajectory, padded with its final state after it reaches its goal."""

    features: jax.Array  # [T, d] features at t = 0 .. T - 1
    last: jax.Array  # [] int32, index of the first goal state (T - 1 if the goal was not reached)
    reached: jax.Array  # [] bool


def _first_index(hit: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Index of the first True along the last axis (the last index if none) and whether there is one."""
    reached = jnp.any(hit, axis=-1)
    last = jnp.where(reached, jnp.argmax(hit, axis=-1), hit.shape[-1] - 1)
    return last.astype(jnp.int32), reached


def expert_rollout(params: MountainCarParams, p0: jax.Array, horizon: int = DEMO_HORIZON) -> Trajectory:
    """The expert from (p0, v = 0), stopped at the goal and padded with the goal state to ``horizon``."""

    def body(state, _):
        at_goal = mountain_car_at_goal(params, state)
        nxt = mountain_car_step(params, state, expert_action(state))
        nxt = jax.tree.map(lambda a, b: jnp.where(at_goal, a, b), state, nxt)
        return nxt, (mountain_car_features(state), at_goal)

    dtype = default_float()
    state0 = MountainCarState(jnp.asarray(p0, dtype), jnp.zeros((), dtype))
    _, (x, at_goal) = jax.lax.scan(body, state0, None, length=horizon)
    last, reached = _first_index(at_goal)
    return Trajectory(x, last, reached)


def expert_demos(
    params: MC2PendulumParams,
    key: jax.Array,
    c: jax.Array,
    n_demos: int = N_DEMOS,
    horizon: int = DEMO_HORIZON,
) -> jax.Array:
    """Expert demonstrations x [M, H, 2] from the standard start distribution p ~ U[-0.6, -0.4], v = 0.

    Each runs until the goal p >= 0.45, then stays at its goal state up to H (docs/design.md 3.3, 4.3). ``c`` is the
    condition index, unused: there is one task.
    """
    del c
    p0 = _uniform(key, (n_demos,), params.car.start_low, params.car.start_high)
    return jax.vmap(lambda p: expert_rollout(params.car, p, horizon).features)(p0)


def _pendulum_rollout(
    params: PendulumParams,
    inputs: jax.Array,
    absorb: bool = True,
    state0: PendulumState | None = None,
    policy=None,
) -> Trajectory:
    """Pendulum from ``state0`` (hanging at rest by default) for ``len(inputs)`` steps; upright absorbs when
    ``absorb``.

    ``policy(state, input_t) -> torque`` closes the loop; without one the inputs [T-1] are open-loop torques.
    """

    def body(state, x):
        up = pendulum_upright(params, state)
        nxt = pendulum_step(params, state, x if policy is None else policy(state, x))
        if absorb:
            nxt = jax.tree.map(lambda a, b: jnp.where(up, a, b), state, nxt)
        return nxt, (pendulum_features(state), up)

    state0 = pendulum_init_state() if state0 is None else state0
    final, (y, up) = jax.lax.scan(body, state0, inputs)
    y = jnp.concatenate([y, pendulum_features(final)[None]], axis=0)
    up = jnp.concatenate([up, pendulum_upright(params, final)[None]], axis=0)
    last, reached = _first_index(up)
    return Trajectory(y, last, reached)


def reirl_samples(
    params: MC2PendulumParams,
    key: jax.Array,
    n: int = N_REIRL,
    horizon: int = REIRL_HORIZON,
    start: str = "hanging",
) -> jax.Array:
    """REIRL's sampled trajectories obs [N, H, 2]: uniform random torques on [-2, 2].

    ``start="hanging"`` (the task's own d_0, docs/design.md 3.3): from hanging at rest; ``"uniform"`` (the literal
    variant a prototype found to fail): theta uniform on the circle and theta_dot uniform on the speed range.
    Upright is absorbing, as the goal is in the demonstrations (docs/design.md 3.3); from rest, uniform torques
    reach upright within 200 steps almost never.
    """
    tmax = params.pendulum.max_torque
    k_torque, k_start = jax.random.split(key)
    torques = _uniform(k_torque, (n, horizon - 1), -tmax, tmax)
    if start == "hanging":
        starts = jax.tree.map(lambda a: jnp.broadcast_to(a, (n,)), pendulum_init_state())
    elif start == "uniform":
        k_th, k_thd = jax.random.split(k_start)
        vmax = params.pendulum.max_speed
        starts = PendulumState(
            _uniform(k_th, (n,), -jnp.pi, jnp.pi),
            _uniform(k_thd, (n,), -vmax, vmax),
        )
    else:
        raise ValueError(f"start={start!r} is not 'hanging' or 'uniform'")
    return jax.vmap(lambda u, s0: _pendulum_rollout(params.pendulum, u, state0=s0).features)(torques, starts)
