"""The two systems' physics: gymnasium's mountain car (expert) and pendulum (agent), as pure steps.

Expert: the continuous mountain car of gymnasium's ``MountainCarContinuous-v0`` (Moore 1990; gymnasium
``envs/classic_control/continuous_mountain_car.py``), expert features x = (p, v).
Agent: the torque-limited pendulum of gymnasium's ``Pendulum-v1`` (``envs/classic_control/pendulum.py``),
started hanging at rest; an episode ends within ``upright_tol`` = 0.25 rad of upright, or after 500 steps.

Both steps are pure functions ``step(params, state, action) -> state`` with the physics constants in a params
NamedTuple (as gymnax does), so they can be vmapped over; tests check them step by step against gymnasium.
The draws of starts and inputs are made in float32 (``_uniform``, ``_normal``), so an x64 run sees the same numbers.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class MountainCarParams(NamedTuple):
    """Physics of gymnasium's ``MountainCarContinuous-v0``."""

    power: float = 0.0015
    gravity: float = 0.0025  # the cos(3p) slope term's coefficient
    max_speed: float = 0.07
    min_position: float = -1.2
    max_position: float = 0.6
    min_action: float = -1.0
    max_action: float = 1.0
    goal_position: float = 0.45
    start_low: float = -0.6  # start distribution p ~ U[start_low, start_high], v = 0
    start_high: float = -0.4


class MountainCarState(NamedTuple):
    position: jax.Array  # []
    velocity: jax.Array  # []


class PendulumParams(NamedTuple):
    """Physics of gymnasium's ``Pendulum-v1``, plus this task's upright tolerance."""

    max_speed: float = 8.0
    max_torque: float = 2.0
    dt: float = 0.05
    g: float = 10.0
    m: float = 1.0
    l: float = 1.0
    upright_tol: float = 0.25


class PendulumState(NamedTuple):
    theta: jax.Array  # [] gymnasium's convention: 0 upright, pi hanging, unwrapped
    theta_dot: jax.Array  # []


# ----------------------------------------------------------------------------------------------------------
# Random draws


def _float_dtype():
    return jax.dtypes.canonicalize_dtype(jnp.float64)  # float32 unless x64 is on


def _uniform(key, shape, minval, maxval):
    """U[minval, maxval) drawn in float32, so a float64 run (experiment.x64) sees the numbers of a float32 run."""
    return jax.random.uniform(key, shape, jnp.float32, minval, maxval).astype(_float_dtype())


def _normal(key, shape):
    """N(0, 1) drawn in float32 (the same numbers under x64)."""
    return jax.random.normal(key, shape, jnp.float32).astype(_float_dtype())


# ----------------------------------------------------------------------------------------------------------
# Dynamics


def mountain_car_step(
    params: MountainCarParams, state: MountainCarState, action: jax.Array
) -> MountainCarState:
    """One step of ``MountainCarContinuous-v0``, in gymnasium's order of updates.

    Args:
      action: [] force; clipped to [min_action, max_action] as gymnasium does.
    """
    force = jnp.clip(action, params.min_action, params.max_action)
    velocity = state.velocity + force * params.power - params.gravity * jnp.cos(3.0 * state.position)
    velocity = jnp.clip(velocity, -params.max_speed, params.max_speed)
    position = jnp.clip(state.position + velocity, params.min_position, params.max_position)
    # The left wall is inelastic: gymnasium zeroes a velocity that would push further into it.
    velocity = jnp.where((position == params.min_position) & (velocity < 0), 0.0, velocity)
    return MountainCarState(position, velocity)


def mountain_car_features(state: MountainCarState) -> jax.Array:
    """Expert features x = (p, v) [2]."""
    return jnp.stack([state.position, state.velocity], axis=-1)


def mountain_car_at_goal(params: MountainCarParams, state: MountainCarState) -> jax.Array:
    """Goal p >= 0.45 (docs/design.md 4.3; gymnasium also asks v >= 0, which the expert satisfies on arrival)."""
    return state.position >= params.goal_position


def expert_action(state: MountainCarState) -> jax.Array:
    """Energy-pumping expert a = sign(v), with a = 1 at v = 0 so that it leaves the start at rest."""
    return jnp.where(state.velocity >= 0, 1.0, -1.0)


def default_float():
    """float32, or float64 under ``jax_enable_x64`` (``experiment.x64``): the dtype of the loop carries."""
    return jax.dtypes.canonicalize_dtype(jnp.float64)


def angle_normalize(x: jax.Array) -> jax.Array:
    """Wrap to [-pi, pi), as gymnasium's ``angle_normalize``."""
    return ((x + jnp.pi) % (2.0 * jnp.pi)) - jnp.pi


def pendulum_init_state() -> PendulumState:
    """The task's start: hanging down at rest (theta = pi in gymnasium's convention)."""
    dtype = default_float()
    return PendulumState(jnp.asarray(jnp.pi, dtype), jnp.asarray(0.0, dtype))


def pendulum_step(params: PendulumParams, state: PendulumState, action: jax.Array) -> PendulumState:
    """One step of ``Pendulum-v1``: semi-implicit Euler, speed clipped before the angle update (gymnasium).

    Gymnasium's gravity term is 3 g / (2 l) sin(theta), without m; kept as is for parity.

    Args:
      action: [] torque; clipped to [-max_torque, max_torque].
    """
    u = jnp.clip(action, -params.max_torque, params.max_torque)
    theta_dot = (
        state.theta_dot
        + (3.0 * params.g / (2.0 * params.l) * jnp.sin(state.theta) + 3.0 / (params.m * params.l**2) * u)
        * params.dt
    )
    theta_dot = jnp.clip(theta_dot, -params.max_speed, params.max_speed)
    theta = state.theta + theta_dot * params.dt
    return PendulumState(theta, theta_dot)


def pendulum_features(state: PendulumState) -> jax.Array:
    """Agent features y = (phi, phi_dot) [2], phi = wrap(theta - pi) in [-pi, pi) measured from hanging."""
    phi = angle_normalize(state.theta - jnp.pi)
    return jnp.stack([phi, state.theta_dot], axis=-1)


def pendulum_upright(params: PendulumParams, state: PendulumState) -> jax.Array:
    """Whether the pendulum is within ``upright_tol`` of upright (the episode's end)."""
    return jnp.abs(angle_normalize(state.theta)) <= params.upright_tol
