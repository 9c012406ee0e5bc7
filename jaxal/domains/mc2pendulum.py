"""Mountain car -> pendulum swing-up: continuous states and actions (paper sec. IV-C, Fig. 5; docs/design.md 4.3).

Expert: the continuous mountain car of gymnasium's ``MountainCarContinuous-v0`` (Moore 1990; gymnasium
``envs/classic_control/continuous_mountain_car.py``), expert features x = (p, v).
Agent: the torque-limited pendulum of gymnasium's ``Pendulum-v1`` (``envs/classic_control/pendulum.py``),
started hanging at rest; an episode ends within ``upright_tol`` = 0.25 rad of upright, or after 500 steps.

Both steps are pure functions ``step(params, state, action) -> state`` with the physics constants in a params
NamedTuple (as gymnax does), so they can be vmapped over; tests check them step by step against gymnasium.

Conventions:
- The pendulum state is kept in gymnasium's convention, ``theta`` = 0 upright, unwrapped. Agent features are
  y = (phi, phi_dot) with phi = wrap(theta - pi) in [-pi, pi) measured from the HANGING position, so the only
  cut sits at upright, where an episode ends: a swing-up never crosses it (one step moves at most
  max_speed * dt = 0.4 rad, less than the 0.5 rad upright window, so no trajectory jumps over the window).
- Reward features (REIRL) and DPG features live on 11 x 11 lattices over phi in [-pi, pi] (the whole circle,
  so states near upright on either side are covered) and phi_dot in [-8, 8] (the speed clip), Gaussian
  widths equal to the lattice spacing per dimension (docs/design.md 3.6).
- Trajectory arrays hold states at t = 0 (the start) .. H - 1; a trajectory that reaches its goal stays
  there (goal absorbing, padded with its final state; docs/design.md 3.3).
"""

from __future__ import annotations

import functools
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxal.config import ConfigError, Settings, validate_common
from jaxal.core import dpg, features, metrics
from jaxal.domains.base import Domain

# Decided settings of docs/design.md 4.3; all are keyword arguments below, these are the defaults.
N_DEMOS = 30
DEMO_HORIZON = 200
N_PAIRS = 100  # K corresponding points
N_REIRL = 1000
REIRL_HORIZON = 200
MAX_STEPS = 500  # pendulum episode limit, also the exploration trajectory's limit
N_CANDIDATES = 128  # exploration rollouts tried at once; the first that reaches upright is used
LATTICE = 11
PHI_RANGE = (-np.pi, np.pi)
PHI_DOT_RANGE = (-8.0, 8.0)

CONDITION_LABELS = ("swing-up",)
CONDITION_HAS_TRUTH = (False,)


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


class MC2PendulumParams(NamedTuple):
    """Arrays of the mountain-car -> pendulum domain (sec. IV-C)."""

    car: MountainCarParams
    pendulum: PendulumParams
    reward_centres: jax.Array  # [121, 2] RBF lattice over (phi, phi_dot) for REIRL's reward features
    reward_widths: jax.Array  # [2] lattice spacing per dimension
    dpg_centres: jax.Array  # [121, 2] RBF lattice for the DPG actor/critic features
    dpg_widths: jax.Array  # [2]
    explore_sigma: jax.Array  # [] sd of the Gaussian exploration torque (before the torque clip)
    explore_corr: jax.Array  # [] AR(1) correlation of the exploration noise; 0 = i.i.d. Gaussian
    pump_sd: jax.Array  # [] sd of the noise added to the pumping exploration policy's torque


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


# ----------------------------------------------------------------------------------------------------------
# Features


def lattice(
    n: int = LATTICE, phi_range=PHI_RANGE, phi_dot_range=PHI_DOT_RANGE
) -> tuple[np.ndarray, np.ndarray]:
    """An n x n lattice over (phi, phi_dot): centres [n*n, 2] (phi major), spacing per dimension [2]."""
    phis = np.linspace(*phi_range, n)
    phi_dots = np.linspace(*phi_dot_range, n)
    grid = np.stack(np.meshgrid(phis, phi_dots, indexing="ij"), axis=-1).reshape(-1, 2)
    spacing = np.array([phis[1] - phis[0], phi_dots[1] - phi_dots[0]])
    return grid.astype(np.float32), spacing.astype(np.float32)


def rbf_features(y: jax.Array, centres: jax.Array, widths: jax.Array) -> jax.Array:
    """Gaussian RBFs exp(-|(y - c) / s|^2 / 2), standardised by the per-dimension width s.

    Args:
      y: [..., d] agent features (any leading shape).
      centres: [K, d] lattice centres.
      widths: [d] (or []) widths, the lattice spacing.
    Returns:
      [..., K] features (unnormalised; the same map as ``features.psi`` with kind ``rbf``).
    """
    z = (y[..., None, :] - centres) / widths
    return jnp.exp(-0.5 * jnp.sum(z**2, axis=-1))


def dpg_features(params: MC2PendulumParams, y: jax.Array) -> jax.Array:
    """DPG features psi(s) [..., K + 1]: normalised Gaussian RBFs on the lattice plus a bias (docs/design.md 3.6)."""
    phi = rbf_features(y, params.dpg_centres, params.dpg_widths)
    phi = phi / jnp.sum(phi, axis=-1, keepdims=True)
    return jnp.concatenate([phi, jnp.ones_like(phi[..., :1])], axis=-1)


def agent_psi(params: MC2PendulumParams, obs: jax.Array) -> jax.Array:
    """Reward features psi(y) of agent observations y = (phi, phi_dot) [..., 2] -> [..., 121]."""
    return rbf_features(obs, params.reward_centres, params.reward_widths)


def lattice_axes(centres: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The phi and phi_dot axes [n] of an n x n lattice of centres [n*n, 2] (phi major, as ``lattice``)."""
    n = math.isqrt(centres.shape[0])
    if n * n != centres.shape[0]:
        raise ValueError(f"{centres.shape[0]} centres are not an n x n lattice")
    grid = centres.reshape(n, n, 2)
    return grid[:, 0, 0], grid[0, :, 1]


def trajectory_features(params: MC2PendulumParams, obs: jax.Array, gamma: jax.Array) -> jax.Array:
    """Discounted reward-feature counts sum_{t<H} gamma^t psi(y_t) of trajectories obs [M, H, 2] -> [M, K].

    The lattice's RBFs factor per dimension, psi_ij(y) = a_i(phi) b_j(phi_dot), so the counts are
    sum_t gamma^t a_i(phi_t) b_j(phi_dot_t): 2n exponentials a step and one [n, H] x [H, n] product per
    trajectory, instead of n^2 exponentials and an [M, H, n^2] intermediate (the same numbers as
    ``einsum("t,mtk->mk", gamma^t, agent_psi(obs))``).
    """
    phis, dots = lattice_axes(params.reward_centres)
    w = params.reward_widths
    a = jnp.exp(-0.5 * ((obs[..., 0, None] - phis) / w[0]) ** 2)  # [M, H, n]
    b = jnp.exp(-0.5 * ((obs[..., 1, None] - dots) / w[1]) ** 2)  # [M, H, n]
    discount = gamma ** jnp.arange(obs.shape[-2], dtype=obs.dtype)
    counts = jnp.einsum("mti,mtj->mij", a * discount[:, None], b)
    return counts.reshape(obs.shape[0], -1)


def build_params(
    car: MountainCarParams | None = None,
    pendulum: PendulumParams | None = None,
    lattice_size: int = LATTICE,
    phi_range=PHI_RANGE,
    phi_dot_range=PHI_DOT_RANGE,
    explore_sigma: float = 2.0,
    explore_corr: float = 0.0,
    pump_sd: float = 1.0,
) -> MC2PendulumParams:
    """The domain's params pytree; both lattices default to 11 x 11 over [-pi, pi] x [-8, 8]."""
    centres, spacing = lattice(lattice_size, phi_range, phi_dot_range)
    return MC2PendulumParams(
        car=MountainCarParams() if car is None else car,
        pendulum=PendulumParams() if pendulum is None else pendulum,
        reward_centres=jnp.asarray(centres),
        reward_widths=jnp.asarray(spacing),
        dpg_centres=jnp.asarray(centres),
        dpg_widths=jnp.asarray(spacing),
        explore_sigma=jnp.asarray(explore_sigma, jnp.float32),
        explore_corr=jnp.asarray(explore_corr, jnp.float32),
        pump_sd=jnp.asarray(pump_sd, jnp.float32),
    )


# ----------------------------------------------------------------------------------------------------------
# Trajectories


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


def pump_torque(params: PendulumParams, state: PendulumState, noise_t: jax.Array) -> jax.Array:
    """The energy-pumping exploration policy u = u_max sign(phi_dot) + noise_t, sign(0) = +1 (clipped by the step):
    with Gaussian noise_t, a Gaussian exploration policy (sec. IV-C) whose mean pumps energy.

    Torque along the angular velocity does work u phi_dot >= 0 on the pendulum, so its energy grows until it
    reaches upright; it is the pendulum's counterpart of the mountain-car expert's a = sign(v).
    """
    return jnp.where(state.theta_dot >= 0, params.max_torque, -params.max_torque) + noise_t


def gaussian_torques(sigma: jax.Array, corr: jax.Array, key: jax.Array, n: int) -> jax.Array:
    """Torques sigma * e_t of a Gaussian exploration policy, e_t an AR(1) with N(0, 1) marginals [n].

    ``corr`` = 0 gives i.i.d. N(0, sigma^2) torques (the zero-mean Gaussian exploration policy); the torque clip
    is applied by the step.
    """
    z = _normal(key, (n,))

    def ar1(e, z_t):
        e = corr * e + jnp.sqrt(1.0 - corr**2) * z_t
        return e, e

    _, e = jax.lax.scan(ar1, z[0], z[1:])
    return sigma * jnp.concatenate([z[:1], e])


def exploration_torques(
    params: MC2PendulumParams, key: jax.Array, n: int, policy: str = "pump"
) -> tuple[jax.Array, Any]:
    """The inputs [n] of one exploration rollout and the closed-loop policy that reads them (None: open loop).

    ``pump``: N(0, pump_sd^2) noise added to ``pump_torque``; ``gaussian``: the torques of ``gaussian_torques``.
    """
    if policy == "pump":
        return params.pump_sd * _normal(key, (n,)), functools.partial(pump_torque, params.pendulum)
    if policy == "gaussian":
        return gaussian_torques(params.explore_sigma, params.explore_corr, key, n), None
    raise ValueError(f"policy={policy!r} is not one of {list(EXPLORE_POLICIES)}")


def exploration_trajectory(
    params: MC2PendulumParams,
    key: jax.Array,
    n_candidates: int = N_CANDIDATES,
    max_steps: int = MAX_STEPS,
    select: str = "first",
    policy: str = "pump",
) -> Trajectory:
    """ONE pendulum trajectory from hanging at rest to upright under an exploration policy (sec. IV-C).

    ``policy``: ``pump`` (default; ``pump_torque`` with N(0, 1) noise: it reaches upright in 52-86 steps,
    median 56, over 200 keys) or ``gaussian`` (i.i.d. N(0, 2^2) torques by default: about 9% of its rollouts
    reach upright within 500 steps; the first of 128 takes 175-500 steps, median 402, so most of the
    time-normalised trajectory is near-hanging random motion).
    ``n_candidates`` rollouts of ``max_steps`` steps are run at once (vmap, one key each) and the first
    (``select="first"``) or the shortest (``"shortest"``) that reaches upright is kept, so the result is
    deterministic given ``key``; ``reached`` says whether one did.
    Returns features [max_steps + 1, 2] padded with the upright state after ``last``.
    """

    def one(k):
        inputs, pol = exploration_torques(params, k, max_steps, policy)
        return _pendulum_rollout(params.pendulum, inputs, policy=pol)

    trajs = jax.vmap(one)(jax.random.split(key, n_candidates))
    if select == "first":
        pick = jnp.argmax(trajs.reached)
    elif select == "shortest":
        pick = jnp.argmin(jnp.where(trajs.reached, trajs.last, jnp.iinfo(jnp.int32).max))
    else:
        raise ValueError(f"select={select!r} is not 'first' or 'shortest'")
    return jax.tree.map(lambda a: a[pick], trajs)


def interpolate_trajectory(features: jax.Array, last: jax.Array, k: int = N_PAIRS) -> jax.Array:
    """Resample a trajectory at k equal normalised times (paper sec. IV-C's corresponding-point heuristic).

    The states at t = 0 .. ``last`` are placed at normalised times t / last in [0, 1] and linearly
    interpolated per feature dimension (``numpy.interp``), then sampled at tau_j = j / (k - 1), j < k.

    Args:
      features: [T, d] trajectory features, t = 0 .. T - 1 (entries after ``last`` are ignored).
      last: [] int32 index of the trajectory's final state (>= 1).
    Returns:
      [k, d] features at the k equal times.
    """
    n = features.shape[0]
    pos = jnp.linspace(0.0, 1.0, k) * last.astype(features.dtype)
    i0 = jnp.clip(jnp.floor(pos).astype(jnp.int32), 0, n - 1)
    i1 = jnp.minimum(i0 + 1, jnp.minimum(last, n - 1))
    frac = (pos - i0.astype(features.dtype))[:, None]
    return (1.0 - frac) * features[i0] + frac * features[i1]


def corresponding_points(
    expert: Trajectory, agent: Trajectory, k: int = N_PAIRS
) -> tuple[jax.Array, jax.Array]:
    """Paired samples (x_j, y_j), j < k, in time order: both trajectories at the same k normalised times."""
    return interpolate_trajectory(expert.features, expert.last, k), interpolate_trajectory(
        agent.features, agent.last, k
    )


def pair_trajectories(
    params: MC2PendulumParams,
    key: jax.Array,
    n_candidates: int = N_CANDIDATES,
    max_steps: int = MAX_STEPS,
    select: str = "first",
    policy: str = "pump",
) -> tuple[Trajectory, Trajectory]:
    """The two trajectories behind the corresponding points: (expert demonstration, exploration trajectory).

    The expert runs from a standard start to the goal (``DEMO_HORIZON`` steps at most), the pendulum from
    hanging to upright under the exploration policy ``policy``. ``paired_samples`` uses the same keys, so a
    figure can redraw exactly the trajectories a repetition used.
    """
    k_start, k_explore, _ = jax.random.split(key, 3)
    p0 = _uniform(k_start, (), params.car.start_low, params.car.start_high)
    agent = exploration_trajectory(params, k_explore, n_candidates, max_steps, select, policy)
    return expert_rollout(params.car, p0), agent


def paired_samples(
    params: MC2PendulumParams,
    key: jax.Array,
    n_max: int = N_PAIRS,
    n_candidates: int = N_CANDIDATES,
    max_steps: int = MAX_STEPS,
    select: str = "first",
    policy: str = "pump",
) -> tuple[jax.Array, jax.Array]:
    """Corresponding points x [n_max, 2] (mountain car) and y [n_max, 2] (pendulum) of sec. IV-C.

    One expert demonstration from a standard start to the goal and one exploration trajectory from hanging to
    upright, resampled at n_max equal normalised times, then put in a random order so that any prefix is a
    valid smaller sample set (the Domain interface).
    """
    k_perm = jax.random.split(key, 3)[2]
    expert, agent = pair_trajectories(params, key, n_candidates, max_steps, select, policy)
    x, y = corresponding_points(expert, agent, n_max)
    order = jax.random.permutation(k_perm, jnp.arange(n_max, dtype=jnp.int32))
    return x[order], y[order]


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


# ----------------------------------------------------------------------------------------------------------
# The pendulum as a DPG task (jaxal.core.dpg)


class PendulumTaskParams(NamedTuple):
    """What the DPG task functions read: the domain, the reward weights and the start angle."""

    domain: MC2PendulumParams
    reward_theta: jax.Array  # [121] weights of the reward features (normalised by the caller, docs/design.md 3.6)
    reward_offset: jax.Array | float = 0.0  # [] added to the reward (the shifted normalisation of docs/design.md 3.6)
    start_phi: jax.Array | float = 0.0  # [] start angle from hanging, at rest (0: the task's start)


def _task_init(tp: PendulumTaskParams, key: jax.Array) -> PendulumState:
    del key
    s0 = pendulum_init_state()
    return s0._replace(theta=s0.theta + jnp.asarray(tp.start_phi, s0.theta.dtype))


def eval_start_angles(n: int) -> np.ndarray:
    """n start angles phi from hanging [n], equally spaced strictly between the two sides of upright.

    phi_j = -pi + 2 pi (j + 1) / (n + 1): the circle cut into n + 1 equal arcs at upright; with n = 16 the
    spacing is 0.37 rad, so no start lies in the default 0.25 rad upright window.
    """
    return (-np.pi + 2.0 * np.pi * np.arange(1, n + 1) / (n + 1)).astype(np.float32)


def _task_step(tp: PendulumTaskParams, state: PendulumState, action: jax.Array) -> PendulumState:
    return pendulum_step(tp.domain.pendulum, state, action)


def _task_psi(tp: PendulumTaskParams, state: PendulumState) -> jax.Array:
    return dpg_features(tp.domain, pendulum_features(state))


def _task_terminal(tp: PendulumTaskParams, state: PendulumState) -> jax.Array:
    return pendulum_upright(tp.domain.pendulum, state)


def estimated_reward(tp: PendulumTaskParams, state: PendulumState) -> jax.Array:
    """R_hat(s') = theta^T psi(y(s')) + offset, the REIRL reward on the next state's features."""
    return agent_psi(tp.domain, pendulum_features(state)) @ tp.reward_theta + tp.reward_offset


def handmade_reward(tp: PendulumTaskParams, state: PendulumState) -> jax.Array:
    """The control test's reward (cos th - 1) / 2 in [-1, 0], th from upright (docs/design.md 3.6)."""
    del tp
    return 0.5 * (jnp.cos(state.theta) - 1.0)


# Module-level tasks: a DPGTask of the same functions compares equal, so jit caches across calls.
PENDULUM_TASK = dpg.DPGTask(_task_init, _task_step, _task_psi, estimated_reward, _task_terminal)
PENDULUM_HANDMADE_TASK = dpg.DPGTask(_task_init, _task_step, _task_psi, handmade_reward, _task_terminal)


def n_dpg_features(params: MC2PendulumParams) -> int:
    """K of the DPG features: lattice size plus the bias."""
    return params.dpg_centres.shape[0] + 1


# ==========================================================================================================
# The experiment of sec. IV-C (``python -m jaxal domain=mc2pendulum``; docs/mc2pendulum.md)
#
# Phase 1 is the engine's batch (jaxal.experiment.run_batch): per trial, the corresponding points, the LSCDE
# and linear maps, the mapped feature expectation of the demonstrations and REIRL, for every method in one
# jitted call vmapped over the trials. Phase 2 is COPDAC-Q on each estimated reward, vmapped over
# [methods x trials] and run in jitted chunks of episodes with a Python loop over the chunks only (progress).

REWARD_NORMS = ("maxabs", "shifted")
PAIRS_MODES = ("per_trial", "shared")
REIRL_STARTS = ("hanging", "uniform")
EXPLORE_SELECT = ("first", "shortest")
EXPLORE_POLICIES = ("pump", "gaussian")
# Engine methods this domain runs (there is no agent ground truth, so no Optimal baseline), with their labels.
METHOD_LABELS = {
    "Proposed": "LSCDE",
    "Proposed (density)": "LSCDE (density)",
    "Proposed (per-dim)": "LSCDE (per-dim)",
    "LinearRegression": "LinearRegression",
    "Random": "Random",
}
METHOD_COLOURS = {
    "Proposed": "tab:blue",
    "LinearRegression": "tab:red",
    "Proposed (density)": "tab:cyan",
    "Proposed (per-dim)": "tab:purple",
    "Random": "tab:gray",
}
TABLE_METRICS = ("mean_steps", "first_below_episode", "success_share", "final_ma_below", "starts_success_share")
DPG_STREAM = 0xD96  # fold_in constant: DPG's keys per trial, independent of the engine's repetition sub-keys
SHARED_PAIRS_STREAM = 0xC0FFEE  # fold_in constant of the corresponding points when drawn once for all trials


@dataclass(frozen=True)
class DPGConfig:
    """``domain.dpg.*``: COPDAC-Q on each estimated reward (docs/design.md 3.6)."""

    n_episodes: int = 1000
    max_steps: int = 500  # episode limit; also the greedy evaluation's limit
    sigma_b: float = 1.0  # behaviour noise sd (fixed)
    a_theta: float = 0.1
    a_w: float = 0.03
    a_v: float = 0.03
    gamma: float = 0.98
    chunk: int = 50  # episodes per jitted call (progress is printed after each)
    window: int = 50  # moving-average window of the learning curves (paper: 50)
    threshold: float = 200.0  # first_below_episode: first episode whose moving average is below this
    project_actor: bool = True  # docs/design.md 3.6's projected actor step; false = the literal update
    reward_norm: str = "maxabs"  # maxabs: R / max|R| over the lattice | shifted: (R - max) / (max - min)
    eval_starts: int = 16  # starts_success_share: the final greedy policy from this many angles at rest


@dataclass(frozen=True)
class Config:
    """``domain.*`` keys of mountain car -> pendulum (configs/domain/mc2pendulum.yaml)."""

    name: str = "mc2pendulum"
    n_paired: int = N_PAIRS  # K corresponding points
    n_demos: int = N_DEMOS  # expert demonstrations
    horizon: int = DEMO_HORIZON  # demonstration and REIRL-sample horizon H
    pairs: str = "per_trial"  # per_trial: each trial draws its own two trajectories | shared: drawn once
    explore_policy: str = "pump"  # pump: u_max sign(phi_dot) + noise | gaussian: i.i.d. (or AR(1)) torques
    explore_pump_sd: float = 1.0  # sd of the pumping policy's torque noise
    explore_sigma: float = 2.0  # sd of the Gaussian exploration torque
    explore_corr: float = 0.0  # AR(1) correlation of the exploration noise (0 = i.i.d.)
    explore_candidates: int = N_CANDIDATES
    explore_max_steps: int = MAX_STEPS
    explore_select: str = "first"  # first | shortest candidate that reaches upright
    reirl_start: str = "hanging"  # REIRL samples' start: hanging (the task's d_0) | uniform (literal variant)
    upright_tol: float = 0.25  # rad; the episode ends within this of upright
    lattice: int = LATTICE  # n x n RBF lattice of the reward and DPG features
    dpg: DPGConfig = field(default_factory=DPGConfig)


def _check(cond: bool, key: str, value: Any, allowed: str) -> None:
    if not cond:
        raise ConfigError(key, value, allowed)


def _finite(v) -> bool:
    # finite in float32 too: the values become float32 arrays
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and abs(v) <= 1e30


def validate(s: Settings) -> None:
    """Rules of this domain on top of ``validate_common`` (ConfigError names the key, value and what is allowed)."""
    d, g = s.domain, s.domain.dpg
    validate_common(s, d.n_paired, d.n_demos, d.horizon)
    allowed = list(METHOD_LABELS)
    for m in s.experiment.methods:
        _check(m in METHOD_LABELS, "experiment.methods", m,
               f"each one of {allowed} (the pendulum has no ground-truth reward, so no Optimal baseline)")
    _check(s.experiment.sweep.n_paired is None, "experiment.sweep.n_paired", s.experiment.sweep.n_paired,
           "null (mc2pendulum has no sweep; set domain.n_paired)")
    _check(s.features.kind == "rbf", "features.kind", s.features.kind,
           "rbf (the pendulum's reward features are the RBF lattice of domain.lattice)")
    _check(d.horizon >= 2, "domain.horizon", d.horizon, "an integer >= 2")
    _check(d.pairs in PAIRS_MODES, "domain.pairs", d.pairs, f"one of {list(PAIRS_MODES)}")
    _check(d.explore_policy in EXPLORE_POLICIES, "domain.explore_policy", d.explore_policy,
           f"one of {list(EXPLORE_POLICIES)}")
    _check(_finite(d.explore_pump_sd) and d.explore_pump_sd >= 0, "domain.explore_pump_sd", d.explore_pump_sd,
           "a sd >= 0")
    _check(_finite(d.explore_sigma) and d.explore_sigma > 0, "domain.explore_sigma", d.explore_sigma, "a sd > 0")
    _check(_finite(d.explore_corr) and 0 <= d.explore_corr < 1, "domain.explore_corr", d.explore_corr,
           "a correlation in [0, 1)")
    _check(d.explore_candidates >= 1, "domain.explore_candidates", d.explore_candidates, "an integer >= 1")
    _check(d.explore_max_steps >= 1, "domain.explore_max_steps", d.explore_max_steps, "an integer >= 1")
    _check(d.explore_select in EXPLORE_SELECT, "domain.explore_select", d.explore_select,
           f"one of {list(EXPLORE_SELECT)}")
    _check(d.reirl_start in REIRL_STARTS, "domain.reirl_start", d.reirl_start, f"one of {list(REIRL_STARTS)}")
    _check(_finite(d.upright_tol) and 0 < d.upright_tol < np.pi, "domain.upright_tol", d.upright_tol,
           "an angle in (0, pi) rad")
    _check(d.lattice >= 2, "domain.lattice", d.lattice, "an integer >= 2")
    for key, v in (("n_episodes", g.n_episodes), ("max_steps", g.max_steps), ("chunk", g.chunk),
                   ("window", g.window)):
        _check(v >= 1, f"domain.dpg.{key}", v, "an integer >= 1")
    _check(g.eval_starts >= 1, "domain.dpg.eval_starts", g.eval_starts, "an integer >= 1")
    for key, v in (("sigma_b", g.sigma_b), ("a_theta", g.a_theta), ("a_w", g.a_w), ("a_v", g.a_v)):
        _check(_finite(v) and v >= 0, f"domain.dpg.{key}", v, "a finite value >= 0")
    _check(g.window <= g.n_episodes, "domain.dpg.window", g.window,
           f"at most domain.dpg.n_episodes ({g.n_episodes}): the moving average needs one full window")
    _check(_finite(g.gamma) and 0 <= g.gamma < 1, "domain.dpg.gamma", g.gamma, "a discount rate in [0, 1)")
    _check(_finite(g.threshold) and g.threshold > 0, "domain.dpg.threshold", g.threshold, "a step count > 0")
    _check(g.reward_norm in REWARD_NORMS, "domain.dpg.reward_norm", g.reward_norm,
           f"one of {list(REWARD_NORMS)}")


def params_from_settings(s: Settings) -> MC2PendulumParams:
    d = s.domain
    return build_params(
        pendulum=PendulumParams(upright_tol=float(d.upright_tol)),
        lattice_size=d.lattice,
        explore_sigma=d.explore_sigma,
        explore_corr=d.explore_corr,
        pump_sd=d.explore_pump_sd,
    )


def pairs_key(s: Settings, rep_key: jax.Array) -> jax.Array:
    """The key of a trial's corresponding points: its own (``per_trial``) or one for all trials (``shared``)."""
    if s.domain.pairs == "shared":
        return jax.random.fold_in(jax.random.key(s.experiment.seed), SHARED_PAIRS_STREAM)
    from jaxal.experiment import repetition_subkeys

    return repetition_subkeys(rep_key).pairs


def lattice_rewards(params: MC2PendulumParams, theta: jax.Array) -> jax.Array:
    """R_hat at the reward lattice's centres: theta [..., K] -> [..., K] (the reference for normalising)."""
    return theta @ agent_psi(params, params.reward_centres).T


def normalise_reward(params: MC2PendulumParams, theta: jax.Array, mode: str) -> tuple[jax.Array, jax.Array]:
    """(reward_theta, reward_offset) of the reward DPG learns from (docs/design.md 3.6), for theta [..., K].

    ``maxabs``: r = R_hat / max over the lattice centres of |R_hat| (the REIRL dual is unbounded here, so the
    scale of R_hat is arbitrary and would act as a hidden step size); ``shifted``: (R_hat - max) / (max - min).
    A constant reward (all zero on the lattice) stays 0.
    """
    r = lattice_rewards(params, theta)
    if mode == "maxabs":
        scale = jnp.max(jnp.abs(r), axis=-1)
        scale = jnp.where(scale > 0, scale, 1.0)
        return theta / scale[..., None], jnp.zeros_like(scale)
    hi, lo = jnp.max(r, axis=-1), jnp.min(r, axis=-1)
    span = jnp.where(hi > lo, hi - lo, 1.0)
    return theta / span[..., None], -hi / span


def build(s: Settings) -> Domain:
    """Mountain car -> pendulum as a ``Domain`` (docs/design.md 4.3); DPG runs after the batch, in ``run``."""
    d = s.domain
    params = params_from_settings(s)
    fmap = features.FeatureMap(params.reward_centres, params.reward_widths)
    n_samples = s.reirl.n_samples
    explore = (d.explore_candidates, d.explore_max_steps, d.explore_select, d.explore_policy)

    def paired(p, key, n_max):
        if d.pairs == "shared":
            key = pairs_key(s, key)
        return paired_samples(p, key, n_max, *explore)

    def demos(p, key, c):
        return expert_demos(p, key, c, d.n_demos, d.horizon)

    def agent_demos(p, key, c, kind_: str):
        del c
        if kind_ == "random":  # the Random baseline: uniform random torques from the task's start
            return reirl_samples(p, key, d.n_demos, d.horizon, "hanging")
        raise ValueError("mc2pendulum has no optimal agent demonstrations (no ground-truth reward)")

    def samples(p, key):
        return reirl_samples(p, key, n_samples, d.horizon, d.reirl_start)

    def evaluate(p, c, theta, theta_half, gamma):
        """Cheap diagnostics of R_hat on the lattice (normalised by max |R_hat|); DPG runs afterwards."""
        del c, gamma
        r = lattice_rewards(p, theta)
        scale = jnp.max(jnp.abs(r))
        scale = jnp.where(scale > 0, scale, 1.0)
        ties = metrics.argmax_ties(r)
        argmax = metrics.tied_mean(jnp.abs(p.reward_centres), r)
        upright = jnp.array([[jnp.pi, 0.0], [-jnp.pi, 0.0]], r.dtype)
        return {
            "reward_upright": jnp.mean(agent_psi(p, upright) @ theta) / scale,
            "reward_hanging": agent_psi(p, jnp.zeros(2, r.dtype)) @ theta / scale,
            "reward_argmax_abs_phi": argmax[0],
            "reward_argmax_abs_phi_dot": argmax[1],
            "constant_reward": jnp.all(ties),
            "argmax_stable": jnp.all(ties == metrics.argmax_ties(lattice_rewards(p, theta_half))),
        }

    return Domain(
        name="mc2pendulum",
        condition_labels=CONDITION_LABELS,
        condition_has_truth=CONDITION_HAS_TRUTH,
        feature_kind="rbf",
        feature_map=fmap,
        params=params,
        paired_samples=paired,
        expert_demos=demos,
        agent_demos=agent_demos,
        reirl_samples=samples,
        trajectory_features=trajectory_features,
        evaluate=evaluate,
    )


# ----------------------------------------------------------------------------------------------------------
# Phase 2: COPDAC-Q over [methods x trials], in chunks

# vmap axes of a batch of DPG carries: weights and reward per run, hyperparameters and physics shared.
CARRY_AXES = dpg.DPGCarry(
    weights=0, hyper=None,
    task_params=PendulumTaskParams(domain=None, reward_theta=0, reward_offset=0, start_phi=None),
)


@functools.cache
def dpg_chunk_fn(static: dpg.DPGStatic):
    """jit(vmap) of a scan over episodes: (carries [B], keys [B, n]) -> (carries, steps [B, n] int32).

    Each episode has its own key (split once from the trial's key), so the numbers do not depend on the
    chunk size. Module-level and cached, so multirun jobs in one process reuse the compiled executable.
    """

    def one(carry, keys):
        return jax.lax.scan(lambda c, k: dpg.episode(PENDULUM_TASK, static, c, k), carry, keys)

    return jax.jit(jax.vmap(one, in_axes=(CARRY_AXES, 0), out_axes=(CARRY_AXES, 0)))


@functools.cache
def greedy_fn(static: dpg.DPGStatic):
    """jit(vmap) of the deterministic policy's episode: carries [B] -> GreedyEpisode of [B]."""
    key = jax.random.key(0)  # unused by the pendulum's deterministic start
    return jax.jit(jax.vmap(lambda c: dpg.greedy_episode_length(PENDULUM_TASK, static, c, key),
                            in_axes=(CARRY_AXES,)))


@functools.cache
def greedy_starts_fn(static: dpg.DPGStatic):
    """jit(vmap) of the deterministic policy's episodes from given starts: (carries [B], phis [S]) ->
    GreedyEpisode of [B, S]."""
    key = jax.random.key(0)

    def from_starts(carry, phis):
        def one(phi):
            c = carry._replace(task_params=carry.task_params._replace(start_phi=phi))
            return dpg.greedy_episode_length(PENDULUM_TASK, static, c, key)

        return jax.vmap(one)(phis)

    return jax.jit(jax.vmap(from_starts, in_axes=(CARRY_AXES, None)))


def first_below(moving_avg: np.ndarray, threshold: float, window: int) -> np.ndarray:
    """First episode (1-based) whose full-window moving average is below ``threshold`` [...]; NaN if none.

    Episodes before the first full window are skipped (their average covers fewer episodes).
    """
    below = moving_avg < threshold
    below[..., : window - 1] = False
    first = np.argmax(below, axis=-1).astype(np.float64) + 1.0
    return np.where(np.any(below, axis=-1), first, np.nan)


class DPGOutcome(NamedTuple):
    """Host-side results of phase 2, shaped [M, R, ...]."""

    steps: np.ndarray  # [M, R, E] int: steps of every learning episode (behaviour policy)
    greedy_steps: np.ndarray  # [M, R] int: the final deterministic policy's steps
    greedy_reached: np.ndarray  # [M, R] bool
    starts_reached: np.ndarray  # [M, R, S] bool: the final deterministic policy from each start angle at rest
    greedy_by_chunk: np.ndarray  # [M, R, n_chunks] int: the deterministic policy's steps after each chunk
    episodes_by_chunk: np.ndarray  # [n_chunks] int: episodes done at the end of each chunk
    compile_s: float
    run_s: float


def run_dpg(
    params: MC2PendulumParams, s: Settings, theta: np.ndarray, labels: list[str], stage=print
) -> DPGOutcome:
    """COPDAC-Q on every estimated reward theta [M, R, K] at once, in jitted chunks with progress.

    Trial r uses the same DPG keys under every method (common random numbers, as in phase 1).
    """
    from jaxal.experiment import repetition_keys

    g = s.domain.dpg
    n_methods, n_trials = theta.shape[:2]
    n_runs, n_ep = n_methods * n_trials, g.n_episodes
    dtype = jnp.float64 if s.experiment.x64 else jnp.float32
    static = dpg.DPGStatic(max_steps=g.max_steps, project_actor=g.project_actor)
    hyper = dpg.DPGHyper(*(jnp.asarray(v, dtype) for v in (
        g.sigma_b, g.a_theta, g.a_w, g.a_v, g.gamma, params.pendulum.max_torque)))
    reward_theta, reward_offset = normalise_reward(params, jnp.asarray(theta, dtype).reshape(n_runs, -1),
                                                   g.reward_norm)
    n_feat = n_dpg_features(params)
    zeros = jnp.zeros((n_runs, n_feat), dtype)
    carry = dpg.DPGCarry(dpg.DPGWeights(zeros, zeros, zeros), hyper,
                         PendulumTaskParams(params, reward_theta, reward_offset))
    trial_keys = jax.vmap(lambda k: jax.random.fold_in(k, DPG_STREAM))(
        repetition_keys(s.experiment.seed, n_trials))
    episode_keys = jax.vmap(lambda k: jax.random.split(k, n_ep))(trial_keys)  # [R, E]
    episode_keys = episode_keys[jnp.tile(jnp.arange(n_trials), n_methods)]  # [M * R, E], method-major

    sizes = [min(g.chunk, n_ep - i) for i in range(0, n_ep, g.chunk)]
    chunk_fn, greedy = dpg_chunk_fn(static), greedy_fn(static)
    t0 = time.perf_counter()
    compiled = {n: chunk_fn.lower(carry, episode_keys[:, :n]).compile() for n in sorted(set(sizes))}
    greedy_c = greedy.lower(carry).compile()
    compile_s = time.perf_counter() - t0

    steps = np.zeros((n_runs, n_ep), np.int32)
    greedy_by_chunk, done_by_chunk = [], []
    t1 = time.perf_counter()
    done = 0
    for n in sizes:
        carry, st = compiled[n](carry, episode_keys[:, done : done + n])
        steps[:, done : done + n] = np.asarray(st)  # waits for the chunk
        done += n
        greedy_by_chunk.append(np.asarray(greedy_c(carry).steps))
        done_by_chunk.append(done)
        recent = steps[:, max(0, done - g.window) : done].mean(axis=1).reshape(n_methods, n_trials).mean(axis=1)
        parts = " | ".join(f"{lab} {v:.1f}" for lab, v in zip(labels, recent, strict=True))
        stage(f"DPG episodes {done}/{n_ep} ({time.perf_counter() - t1:.1f} s): moving-average steps "
              f"(last {min(g.window, done)}, mean of {n_trials} trials) {parts}")
    final = greedy_c(carry)
    final_steps, reached = np.asarray(final.steps), np.asarray(final.reached)
    phis = jnp.asarray(eval_start_angles(g.eval_starts), dtype)
    starts_reached = np.asarray(greedy_starts_fn(static)(carry, phis).reached)
    run_s = time.perf_counter() - t1
    shape = (n_methods, n_trials)
    return DPGOutcome(
        steps=steps.reshape(shape + (n_ep,)),
        greedy_steps=final_steps.reshape(shape),
        greedy_reached=reached.reshape(shape),
        starts_reached=starts_reached.reshape(shape + (g.eval_starts,)),
        greedy_by_chunk=np.stack(greedy_by_chunk, axis=-1).reshape(shape + (len(sizes),)),
        episodes_by_chunk=np.asarray(done_by_chunk),
        compile_s=compile_s,
        run_s=run_s,
    )


def dpg_metrics(out: DPGOutcome, s: Settings) -> tuple[dict, np.ndarray]:
    """Per-trial metrics {name: [M, R]} and the moving-average learning curves [M, R, E]."""
    g = s.domain.dpg
    moving = np.asarray(metrics.moving_average(jnp.asarray(out.steps, jnp.float32), g.window), np.float64)
    return {
        "mean_steps": out.steps.mean(axis=-1),
        "first_below_episode": first_below(moving, g.threshold, g.window),
        "success_share": out.greedy_reached.astype(np.float64),
        "final_ma_below": (moving[..., -1] < g.threshold).astype(np.float64),
        "starts_success_share": out.starts_reached.mean(axis=-1),
        "greedy_steps": out.greedy_steps.astype(np.float64),
        "final_moving_average": moving[..., -1],
    }, moving


# ----------------------------------------------------------------------------------------------------------
# Figures


def _pair_figure_data(params: MC2PendulumParams, s: Settings, n_trials: int) -> dict:
    """The two trajectories and the corresponding points of every trial, redrawn with the batch's keys."""
    from jaxal.experiment import repetition_keys

    d = s.domain
    keys = jax.vmap(lambda k: pairs_key(s, k))(repetition_keys(s.experiment.seed, n_trials))

    @jax.jit
    def one(key):
        expert, agent = pair_trajectories(params, key, d.explore_candidates, d.explore_max_steps, d.explore_select,
                                          d.explore_policy)
        x, y = corresponding_points(expert, agent, d.n_paired)
        return expert, agent, x, y

    expert, agent, x, y = jax.vmap(one)(keys)
    return jax.tree.map(np.asarray, {"expert": expert, "agent": agent, "x": x, "y": y})


def figure_learning(path: str, moving: np.ndarray, s: Settings, methods, labels) -> None:
    """Fig. 5: steps per episode (moving average), mean line and a +-1 sd band over trials, per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxal.report import save_figure

    g = s.domain.dpg
    episodes = np.arange(1, moving.shape[-1] + 1)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for mi, (method, label) in enumerate(zip(methods, labels, strict=True)):
        colour = METHOD_COLOURS.get(method, None)
        mean = moving[mi].mean(axis=0)
        sd = moving[mi].std(axis=0, ddof=1) if moving.shape[1] > 1 else np.zeros_like(mean)
        for trial in moving[mi]:  # thin per-trial lines: with few trials the spread is often bimodal
            ax.plot(episodes, trial, color=colour, lw=0.5, alpha=0.35)
        ax.plot(episodes, mean, color=colour, label=f"{label} (mean, band +-1 sd)", lw=1.8)
        lo, hi = np.clip(mean - sd, 0, g.max_steps), np.clip(mean + sd, 0, g.max_steps)
        ax.fill_between(episodes, lo, hi, color=colour, alpha=0.18, lw=0)
    ax.axhline(g.threshold, color="0.4", ls="--", lw=0.8, label=f"threshold {g.threshold:g}")
    ax.set_xlim(1, episodes[-1])
    ax.set_ylim(0, g.max_steps * 1.04)
    ax.set_xlabel("episode")
    ax.set_ylabel(f"steps per episode (moving average {g.window})")
    ax.set_title(f"Fig. 5: pendulum swing-up, mean and sd over {moving.shape[1]} trials")
    ax.legend(fontsize=8)
    save_figure(fig, path)
    plt.close(fig)


def figure_pairs(path: str, data: dict, s: Settings, trial: int = 0) -> None:
    """The two time-normalised trajectories of one trial and its corresponding points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxal.report import save_figure

    k = s.domain.n_paired
    tau = np.linspace(0.0, 1.0, k)
    panels = [
        ("expert", "x", ("position p", "velocity v"), "mountain car (expert demonstration)"),
        ("agent", "y", ("angle phi from hanging [rad]", "angular velocity [rad/s]"),
         f"pendulum ({s.domain.explore_policy} exploration)"),
    ]
    fig, axes = plt.subplots(2, 3, figsize=(13.0, 6.4))
    for col, (traj_key, pts_key, names, title) in enumerate(panels):
        feats = data[traj_key].features[trial]
        last = int(data[traj_key].last[trial])
        t_norm = np.arange(last + 1) / max(last, 1)
        pts = data[pts_key][trial]
        for row in range(2):
            ax = axes[row, col]
            ax.plot(t_norm, feats[: last + 1, row], color="0.3", lw=1.2, label=f"trajectory ({last} steps)")
            ax.scatter(tau, pts[:, row], c=tau, cmap="viridis", s=12, zorder=3, label=f"{k} corresponding points")
            ax.set_ylabel(names[row])
            if row == 0:
                reached = bool(data[traj_key].reached[trial])
                ax.set_title(title + ("" if reached else " - goal NOT reached"))
                ax.legend(fontsize=7, loc="best")
            else:
                ax.set_xlabel("normalised time")
        ax = axes[col, 2]
        ax.plot(feats[: last + 1, 0], feats[: last + 1, 1], color="0.3", lw=1.0)
        ax.scatter(pts[:, 0], pts[:, 1], c=tau, cmap="viridis", s=12, zorder=3)
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1])
        ax.set_title(("mountain car" if col == 0 else "pendulum") + " phase plane (colour: normalised time)")
    mode = "drawn once for all trials" if s.domain.pairs == "shared" else "drawn per trial"
    fig.suptitle(f"Corresponding points of trial {trial + 1} ({mode}; exploration policy "
                 f"{s.domain.explore_policy})")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def figure_reward(path: str, params: MC2PendulumParams, theta: np.ndarray, data: dict, methods, labels) -> None:
    """Mean over trials of the normalised estimated reward theta^T psi / max|.| on the pendulum's plane."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jaxal.report import save_figure

    phis = np.linspace(-np.pi, np.pi, 91)
    dots = np.linspace(-8.0, 8.0, 81)
    grid = np.stack(np.meshgrid(phis, dots, indexing="xy"), axis=-1)  # [81, 91, 2]
    psi = np.asarray(agent_psi(params, jnp.asarray(grid, jnp.float32)), np.float64)  # [81, 91, K]
    scale = np.max(np.abs(np.asarray(lattice_rewards(params, jnp.asarray(theta, jnp.float32)))), axis=-1)
    fig, axes = plt.subplots(1, len(methods), figsize=(5.2 * len(methods), 3.9), squeeze=False,
                             layout="constrained")
    for mi, ax in enumerate(axes[0]):
        sc = np.where(scale[mi] > 0, scale[mi], 1.0)
        reward = np.mean(np.einsum("abk,rk->rab", psi, theta[mi]) / sc[:, None, None], axis=0)
        im = ax.imshow(reward, origin="lower", extent=(phis[0], phis[-1], dots[0], dots[-1]), aspect="auto",
                       cmap="viridis")
        last = int(data["agent"].last[0])
        y = data["agent"].features[0][: last + 1]
        ax.plot(y[:, 0], y[:, 1], color="white", lw=0.6, alpha=0.7, label="exploration trajectory (trial 1)")
        ax.set_title(f"{labels[mi]}: mean normalised R_hat")
        ax.set_xlabel("angle phi from hanging [rad]")
        ax.set_ylabel("angular velocity [rad/s]")
        fig.colorbar(im, ax=ax, fraction=0.046)
    axes[0][0].legend(fontsize=7, loc="lower left")
    save_figure(fig, path)
    plt.close(fig)


# ----------------------------------------------------------------------------------------------------------
# The run


def tables(s: Settings) -> list:
    from jaxal.runner import TableSpec

    g = s.domain.dpg
    return [TableSpec("table_mc2pendulum", "Mountain car -> pendulum (Fig. 5 summary)", TABLE_METRICS,
                      {"mean_steps": "mean steps", "first_below_episode": f"first MA < {g.threshold:g}",
                       "success_share": "greedy success (hanging)",
                       "final_ma_below": f"final MA{g.window} < {g.threshold:g}",
                       "starts_success_share": f"greedy success ({g.eval_starts} starts)"}, 2)]


def run(settings: Settings, resolved: dict, out_dir: str, t_start: float) -> dict:
    """Phase 1 (the engine's batch: pairs, mappings, REIRL) and phase 2 (COPDAC-Q in chunks), then outputs."""
    from jaxal import config, experiment, report, runner

    s, d, g = settings, settings.domain, settings.domain.dpg
    os.makedirs(out_dir, exist_ok=True)
    methods = list(s.experiment.methods)
    labels = [METHOD_LABELS[m] for m in methods]
    n_trials = s.experiment.n_reps
    t = runner.stage("domain mc2pendulum: building the lattices")
    domain = build(s)
    jax.block_until_ready(domain.params)
    build_s = time.perf_counter() - t
    runner.stage(f"phase 1: corresponding points, mappings {labels} and REIRL for {n_trials} trials in one batch")
    dtype = np.float64 if s.experiment.x64 else np.float32
    res = experiment.run_batch(domain, s, config.dynamic(s, dtype))
    runner.stage(f"phase 1 batch {res.batch_shape} [conditions, methods, sweep, trials]: compile "
                 f"{res.compile_s:.2f} s, run {res.run_s:.2f} s; LSCDE sigma "
                 f"{np.round(res.fit['sigma'][0], 3).tolist()}, lambda {np.round(res.fit['lambda'][0], 4).tolist()}")
    theta = np.asarray(res.theta[0, :, 0])  # [M, R, K]
    n_runs = len(methods) * n_trials
    runner.stage(f"phase 2: COPDAC-Q, {g.n_episodes} episodes of at most {g.max_steps} steps, "
                 f"{len(methods)} mappings x {n_trials} trials = {n_runs} runs vmapped, chunks of {g.chunk}")
    out = run_dpg(domain.params, s, theta, labels, stage=runner.stage)
    runner.stage(f"DPG: compile {out.compile_s:.2f} s, run {out.run_s:.2f} s")
    per_trial, moving = dpg_metrics(out, s)

    cond = list(domain.condition_labels)
    table_metrics = {k: per_trial[k][None] for k in TABLE_METRICS}  # [C=1, M, R]
    spec = tables(s)[0]
    rows = report.long_rows(table_metrics, labels, cond, spec.metrics)
    md = report.write_table(out_dir, spec.name, rows, spec.title, spec.labels, spec.digits)
    pairs = _pair_figure_data(domain.params, s, n_trials)
    if s.experiment.figures:
        figure_learning(os.path.join(out_dir, "fig5_learning.png"), moving, s, methods, labels)
        figure_pairs(os.path.join(out_dir, "fig5_pairs.png"), pairs, s)
        figure_reward(os.path.join(out_dir, "fig5_reward.png"), domain.params, theta, pairs, methods, labels)

    irl = {k: np.asarray(v[0, :, 0]) for k, v in res.metrics.items()}  # [M, R]
    total_s = time.perf_counter() - t_start
    sd = moving.std(axis=1, ddof=1) if n_trials > 1 else np.zeros_like(moving[:, 0])
    results = {
        "domain": d.name,
        "experiment": s.experiment.name,
        "settings": resolved,
        "conditions": cond,
        "methods": methods,
        "labels": labels,
        "batch_shape": list(res.batch_shape),
        "batch_axes": ["condition", "method", "sweep", "trial"],
        "dpg_batch_axes": ["method", "trial"],
        "per_trial": {lab: {**{k: v[mi] for k, v in per_trial.items()}, **{f"irl_{k}": v[mi] for k, v in irl.items()}}
                      for mi, lab in enumerate(labels)},
        "learning_curves": {
            lab: {
                "steps": out.steps[mi],
                "moving_average": moving[mi],
                "moving_average_mean": moving[mi].mean(axis=0),
                "moving_average_sd": sd[mi],
                "greedy_steps_by_chunk": out.greedy_by_chunk[mi],
            }
            for mi, lab in enumerate(labels)
        },
        "episodes_by_chunk": out.episodes_by_chunk,
        "first_below": {"threshold": g.threshold, "window": g.window,
                        "definition": "first episode (1-based, >= window) whose trailing moving average of "
                                      "steps per episode is below threshold; null if never"},
        "pairs": {
            "mode": d.pairs,
            "explore_policy": d.explore_policy,
            "expert_steps": pairs["expert"].last,
            "expert_reached": pairs["expert"].reached,
            "agent_steps": pairs["agent"].last,
            "agent_reached": pairs["agent"].reached,
        },
        "reward_normalisation": d.dpg.reward_norm,
        "lscde": {k: v[0] for k, v in res.fit.items()},
        "summary": {
            **{k: v for k, v in runner.summary(res, s).items() if k != "vi_residual_max"},
            "success": {lab: f"{int(out.greedy_reached[mi].sum())}/{n_trials}" for mi, lab in enumerate(labels)},
            "final_ma_below": {lab: f"{int(per_trial['final_ma_below'][mi].sum())}/{n_trials}"
                               for mi, lab in enumerate(labels)},
            "starts_success_share": {lab: float(per_trial["starts_success_share"][mi].mean())
                                     for mi, lab in enumerate(labels)},
            "pairs_not_reached": int(np.sum(~pairs["agent"].reached) + np.sum(~pairs["expert"].reached)),
        },
        "timing": {
            "build_s": build_s,
            "irl_compile_s": res.compile_s,
            "irl_run_s": res.run_s,
            "dpg_compile_s": out.compile_s,
            "dpg_run_s": out.run_s,
            "compile_s": res.compile_s + out.compile_s,
            "run_s": res.run_s + out.run_s,
            "total_s": total_s,
        },
        "environment": runner.environment(),
    }
    report.write_json(os.path.join(out_dir, "results.json"), results)
    print(md, flush=True)
    succ = ", ".join(f"{lab} {results['summary']['success'][lab]}" for lab in labels)
    runner.stage(f"final deterministic policy swings up from hanging: {succ}")
    ma = ", ".join(f"{lab} {results['summary']['final_ma_below'][lab]}" for lab in labels)
    runner.stage(f"moving average of the last {g.window} episodes below {g.threshold:g}: {ma}")
    st = ", ".join(f"{lab} {results['summary']['starts_success_share'][lab]:.2f}" for lab in labels)
    runner.stage(f"final deterministic policy's swing-up share from {g.eval_starts} start angles at rest: {st}")
    runner.stage(f"wrote results to {out_dir} (total {total_s:.1f} s)")
    return results
