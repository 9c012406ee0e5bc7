"""The RBF lattices over the pendulum's (phi, phi_dot) plane, and the domain's params pytree that holds them.

Agent features are y = (phi, phi_dot) with phi = wrap(theta - pi) in [-pi, pi) measured from the HANGING position
(``dynamics.pendulum_features``). Reward features (REIRL) and DPG features live on 11 x 11 lattices over phi in
[-pi, pi] (the whole circle, so states near upright on either side are covered) and phi_dot in [-8, 8] (the speed
clip), Gaussian widths equal to the lattice spacing per dimension (docs/design.md 3.6).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxal.domains.mc2pendulum.config import LATTICE, PHI_DOT_RANGE, PHI_RANGE
from jaxal.domains.mc2pendulum.dynamics import MountainCarParams, PendulumParams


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


def n_dpg_features(params: MC2PendulumParams) -> int:
    """K of the DPG features: lattice size plus the bias."""
    return params.dpg_centres.shape[0] + 1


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
