"""Mountain car -> pendulum swing-up: continuous states and actions (paper sec. IV-C, Fig. 5; DESIGN 4.3).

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
  widths equal to the lattice spacing per dimension (DESIGN 3.6).
- Trajectory arrays hold states at t = 0 (the start) .. H - 1; a trajectory that reaches its goal stays
  there (goal absorbing, padded with its final state; DESIGN 3.3).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxal.core import dpg

# Decided settings of DESIGN 4.3; all are keyword arguments below, these are the defaults.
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
    """Goal p >= 0.45 (DESIGN 4.3; gymnasium also asks v >= 0, which the expert satisfies on arrival)."""
    return state.position >= params.goal_position


def expert_action(state: MountainCarState) -> jax.Array:
    """Energy-pumping expert a = sign(v), with a = 1 at v = 0 so that it leaves the start at rest."""
    return jnp.where(state.velocity >= 0, 1.0, -1.0)


def angle_normalize(x: jax.Array) -> jax.Array:
    """Wrap to [-pi, pi), as gymnasium's ``angle_normalize``."""
    return ((x + jnp.pi) % (2.0 * jnp.pi)) - jnp.pi


def pendulum_init_state() -> PendulumState:
    """The task's start: hanging down at rest (theta = pi in gymnasium's convention)."""
    return PendulumState(jnp.asarray(jnp.pi, jnp.float32), jnp.asarray(0.0, jnp.float32))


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
    """DPG features psi(s) [..., K + 1]: normalised Gaussian RBFs on the lattice plus a bias (DESIGN 3.6)."""
    phi = rbf_features(y, params.dpg_centres, params.dpg_widths)
    phi = phi / jnp.sum(phi, axis=-1, keepdims=True)
    return jnp.concatenate([phi, jnp.ones_like(phi[..., :1])], axis=-1)


def agent_psi(params: MC2PendulumParams, obs: jax.Array) -> jax.Array:
    """Reward features psi(y) of agent observations y = (phi, phi_dot) [..., 2] -> [..., 121]."""
    return rbf_features(obs, params.reward_centres, params.reward_widths)


def trajectory_features(params: MC2PendulumParams, obs: jax.Array, gamma: jax.Array) -> jax.Array:
    """Discounted reward-feature counts sum_{t<H} gamma^t psi(y_t) of trajectories obs [M, H, 2] -> [M, K]."""
    discount = gamma ** jnp.arange(obs.shape[-2], dtype=obs.dtype)
    return jnp.einsum("t,mtk->mk", discount, agent_psi(params, obs))


def build_params(
    car: MountainCarParams | None = None,
    pendulum: PendulumParams | None = None,
    lattice_size: int = LATTICE,
    phi_range=PHI_RANGE,
    phi_dot_range=PHI_DOT_RANGE,
    explore_sigma: float = 2.0,
    explore_corr: float = 0.0,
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

    state0 = MountainCarState(jnp.asarray(p0, jnp.float32), jnp.zeros((), jnp.float32))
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

    Each runs until the goal p >= 0.45, then stays at its goal state up to H (DESIGN 3.3, 4.3). ``c`` is the
    condition index, unused: there is one task.
    """
    del c
    p0 = jax.random.uniform(key, (n_demos,), minval=params.car.start_low, maxval=params.car.start_high)
    return jax.vmap(lambda p: expert_rollout(params.car, p, horizon).features)(p0)


def _pendulum_rollout(params: PendulumParams, torques: jax.Array, absorb: bool = True) -> Trajectory:
    """Pendulum from hanging at rest under open-loop ``torques`` [T-1]; upright absorbs when ``absorb``."""

    def body(state, u):
        up = pendulum_upright(params, state)
        nxt = pendulum_step(params, state, u)
        if absorb:
            nxt = jax.tree.map(lambda a, b: jnp.where(up, a, b), state, nxt)
        return nxt, (pendulum_features(state), up)

    final, (y, up) = jax.lax.scan(body, pendulum_init_state(), torques)
    y = jnp.concatenate([y, pendulum_features(final)[None]], axis=0)
    up = jnp.concatenate([up, pendulum_upright(params, final)[None]], axis=0)
    last, reached = _first_index(up)
    return Trajectory(y, last, reached)


def gaussian_torques(sigma: jax.Array, corr: jax.Array, key: jax.Array, n: int) -> jax.Array:
    """Torques sigma * e_t of a Gaussian exploration policy, e_t an AR(1) with N(0, 1) marginals [n].

    ``corr`` = 0 gives i.i.d. N(0, sigma^2) torques (the literal Gaussian exploration policy); the torque clip
    is applied by the step.
    """
    z = jax.random.normal(key, (n,))

    def ar1(e, z_t):
        e = corr * e + jnp.sqrt(1.0 - corr**2) * z_t
        return e, e

    _, e = jax.lax.scan(ar1, z[0], z[1:])
    return sigma * jnp.concatenate([z[:1], e])


def exploration_trajectory(
    params: MC2PendulumParams,
    key: jax.Array,
    n_candidates: int = N_CANDIDATES,
    max_steps: int = MAX_STEPS,
    select: str = "first",
) -> Trajectory:
    """ONE pendulum trajectory from hanging at rest to upright, Gaussian exploration policy (sec. IV-C).

    ``n_candidates`` rollouts of ``max_steps`` steps are run at once (vmap, one key each) and the first
    (``select="first"``) or the shortest (``"shortest"``) that reaches upright is kept, so the result is
    deterministic given ``key``. With the defaults (i.i.d. N(0, 2^2) torques) about 9% of rollouts reach
    upright within 500 steps, so all 128 failing has probability about 1e-5; ``reached`` says whether one did.
    Returns features [max_steps + 1, 2] padded with the upright state after ``last``.
    """
    keys = jax.random.split(key, n_candidates)
    torques = jax.vmap(lambda k: gaussian_torques(params.explore_sigma, params.explore_corr, k, max_steps))(
        keys
    )
    trajs = jax.vmap(lambda u: _pendulum_rollout(params.pendulum, u))(torques)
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


def paired_samples(
    params: MC2PendulumParams, key: jax.Array, n_max: int = N_PAIRS
) -> tuple[jax.Array, jax.Array]:
    """Corresponding points x [n_max, 2] (mountain car) and y [n_max, 2] (pendulum) of sec. IV-C.

    One expert demonstration from a standard start to the goal and one exploration trajectory from hanging to
    upright, resampled at n_max equal normalised times, then put in a random order so that any prefix is a
    valid smaller sample set (the Domain interface).
    """
    k_start, k_explore, k_perm = jax.random.split(key, 3)
    p0 = jax.random.uniform(k_start, (), minval=params.car.start_low, maxval=params.car.start_high)
    x, y = corresponding_points(
        expert_rollout(params.car, p0), exploration_trajectory(params, k_explore), n_max
    )
    order = jax.random.permutation(k_perm, n_max)
    return x[order], y[order]


def reirl_samples(
    params: MC2PendulumParams, key: jax.Array, n: int = N_REIRL, horizon: int = REIRL_HORIZON
) -> jax.Array:
    """REIRL's sampled trajectories obs [N, H, 2]: uniform random torques on [-2, 2] from hanging at rest.

    Upright is absorbing, as the goal is in the demonstrations (DESIGN 3.3); from rest, uniform torques
    reach upright within 200 steps almost never.
    """
    tmax = params.pendulum.max_torque
    torques = jax.random.uniform(key, (n, horizon - 1), minval=-tmax, maxval=tmax)
    return jax.vmap(lambda u: _pendulum_rollout(params.pendulum, u).features)(torques)


# ----------------------------------------------------------------------------------------------------------
# The pendulum as a DPG task (jaxal.core.dpg)


class PendulumTaskParams(NamedTuple):
    """What the DPG task functions read: the domain and the reward weights."""

    domain: MC2PendulumParams
    reward_theta: jax.Array  # [121] weights of the reward features (normalised by the caller, DESIGN 3.6)


def _task_init(tp: PendulumTaskParams, key: jax.Array) -> PendulumState:
    del tp, key
    return pendulum_init_state()


def _task_step(tp: PendulumTaskParams, state: PendulumState, action: jax.Array) -> PendulumState:
    return pendulum_step(tp.domain.pendulum, state, action)


def _task_psi(tp: PendulumTaskParams, state: PendulumState) -> jax.Array:
    return dpg_features(tp.domain, pendulum_features(state))


def _task_terminal(tp: PendulumTaskParams, state: PendulumState) -> jax.Array:
    return pendulum_upright(tp.domain.pendulum, state)


def estimated_reward(tp: PendulumTaskParams, state: PendulumState) -> jax.Array:
    """R_hat(s') = theta^T psi(y(s')), the REIRL reward on the next state's features."""
    return agent_psi(tp.domain, pendulum_features(state)) @ tp.reward_theta


def handmade_reward(tp: PendulumTaskParams, state: PendulumState) -> jax.Array:
    """The control test's reward (cos th - 1) / 2 in [-1, 0], th from upright (DESIGN 3.6)."""
    del tp
    return 0.5 * (jnp.cos(state.theta) - 1.0)


# Module-level tasks: a DPGTask of the same functions compares equal, so jit caches across calls.
PENDULUM_TASK = dpg.DPGTask(_task_init, _task_step, _task_psi, estimated_reward, _task_terminal)
PENDULUM_HANDMADE_TASK = dpg.DPGTask(_task_init, _task_step, _task_psi, handmade_reward, _task_terminal)


def n_dpg_features(params: MC2PendulumParams) -> int:
    """K of the DPG features: lattice size plus the bias."""
    return params.dpg_centres.shape[0] + 1
