"""Corresponding points (paper sec. IV-C): one expert demonstration and one exploration trajectory of the
pendulum, both resampled at the same normalised times.

The exploration trajectory runs from hanging at rest to upright under an exploration policy (``pump``: energy
pumping with Gaussian noise, or ``gaussian``: Gaussian torques); a trajectory never crosses the cut of phi at
upright, where it ends (one step moves at most max_speed * dt = 0.4 rad, less than the 0.5 rad upright window).
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxal.config import Settings
from jaxal.core.keys import repetition_keys, repetition_subkeys
from jaxal.domains.mc2pendulum.config import EXPLORE_POLICIES, MAX_STEPS, N_CANDIDATES, N_PAIRS
from jaxal.domains.mc2pendulum.dynamics import PendulumParams, PendulumState, _normal, _uniform
from jaxal.domains.mc2pendulum.lattices import MC2PendulumParams
from jaxal.domains.mc2pendulum.trajectories import Trajectory, _pendulum_rollout, expert_rollout

SHARED_PAIRS_STREAM = 0xC0FFEE  # fold_in constant of the corresponding points when drawn once for all trials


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
    return interpolate_at(features, last, jnp.linspace(0.0, 1.0, k))


def interpolate_at(features: jax.Array, last: jax.Array, tau: jax.Array) -> jax.Array:
    """A trajectory's features [len(tau), d] at normalised times ``tau`` in [0, 1] (the linear interpolation of
    ``interpolate_trajectory``, at any times)."""
    n = features.shape[0]
    pos = tau.astype(features.dtype) * last.astype(features.dtype)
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


def pairs_key(s: Settings, rep_key: jax.Array) -> jax.Array:
    """The key of a trial's corresponding points: its own (``per_trial``) or one for all trials (``shared``)."""
    if s.domain.pairs == "shared":
        return jax.random.fold_in(jax.random.key(s.experiment.seed), SHARED_PAIRS_STREAM)
    return repetition_subkeys(rep_key).pairs


def redraw_pairs(params: MC2PendulumParams, s: Settings, n_trials: int) -> dict:
    """The two trajectories and the corresponding points of every trial, redrawn with the batch's keys (for
    results.json and the figures): {expert, agent: Trajectory of [R, ...], x, y: [R, K, 2]}."""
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


def unpaired_draws(
    params: MC2PendulumParams,
    k_x: jax.Array,
    k_y: jax.Array,
    m: int,
    n_candidates: int = N_CANDIDATES,
    max_steps: int = MAX_STEPS,
    select: str = "first",
    policy: str = "pump",
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, Trajectory, Trajectory]:
    """The draws behind ``unpaired_samples``: (x_u [m, 2], y_u [m, 2], their normalised times tau_x [m], tau_y [m],
    the expert demonstration and the exploration trajectory they were read from), so that a study can place each
    expert sample's counterpart by the pairs' own rule (the same normalised time)."""
    kx_start, kx_tau = jax.random.split(k_x)
    ky_explore, ky_tau = jax.random.split(k_y)
    p0 = _uniform(kx_start, (), params.car.start_low, params.car.start_high)
    expert = expert_rollout(params.car, p0)
    agent = exploration_trajectory(params, ky_explore, n_candidates, max_steps, select, policy)
    tau_x = _uniform(kx_tau, (m,), 0.0, 1.0)
    tau_y = _uniform(ky_tau, (m,), 0.0, 1.0)
    x_u = interpolate_at(expert.features, expert.last, tau_x)
    y_u = interpolate_at(agent.features, agent.last, tau_y)
    return x_u, y_u, tau_x, tau_y, expert, agent


def unpaired_samples(
    params: MC2PendulumParams,
    k_x: jax.Array,
    k_y: jax.Array,
    m: int,
    n_candidates: int = N_CANDIDATES,
    max_steps: int = MAX_STEPS,
    select: str = "first",
    policy: str = "pump",
) -> tuple[jax.Array, jax.Array]:
    """m mountain-car samples x_u [m, 2] and m pendulum samples y_u [m, 2] for the coupling
    (``Domain.unpaired_samples``; docs/alignment.md "On the other domains").

    Each side as ``paired_samples`` draws its own: one expert demonstration from a standard start (from ``k_x``)
    and one exploration trajectory from hanging to upright (from ``k_y``), but each read at m normalised times
    drawn uniformly on [0, 1) with its own key, not at the pairs' common grid. The two trajectories and the two
    sets of times are independent, so no expert sample knows its counterpart. Raw features, as the mapping's
    inputs (LSCDE standardises them itself).
    """
    x_u, y_u, *_ = unpaired_draws(params, k_x, k_y, m, n_candidates, max_steps, select, policy)
    return x_u, y_u
