"""Float64 NumPy oracle for the pendulum's reward diagnostics and learning-curve metrics (docs/mc2pendulum.md):
Gaussian RBF rewards on the lattice, the trailing moving average of episode lengths and its first crossing."""

from __future__ import annotations

import numpy as np


def rbf(y, centres, widths) -> np.ndarray:
    """exp(-|(y - c) / w|^2 / 2) of points y [..., d] for centres [K, d] -> [..., K]."""
    z = (np.asarray(y, np.float64)[..., None, :] - np.asarray(centres, np.float64)) / np.asarray(widths, np.float64)
    return np.exp(-0.5 * np.sum(z**2, axis=-1))


def moving_average(x, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` entries of the last axis (fewer at the start), by an explicit loop."""
    x = np.asarray(x, np.float64)
    out = np.empty_like(x)
    for t in range(x.shape[-1]):
        out[..., t] = x[..., max(0, t - window + 1) : t + 1].mean(axis=-1)
    return out


def first_below(moving, threshold: float, window: int) -> float:
    """First episode (1-based) at or after the first full window whose moving average is below threshold; NaN if
    none."""
    for t in range(window - 1, len(moving)):
        if moving[t] < threshold:
            return float(t + 1)
    return float("nan")


def greedy_episode(actor_theta, centres, widths, pendulum, start_phi: float, max_steps: int):
    """The deterministic policy mu(s) = clip(theta^T psi(s), -u_max, u_max) on gymnasium's Pendulum-v1 (semi-implicit
    Euler, speed clipped before the angle update), from hanging at rest turned by start_phi, until within
    ``upright_tol`` of upright or ``max_steps`` steps. psi: the lattice's RBFs normalised to sum 1, plus a bias.

    Returns (steps, reached, margin): margin is the closest any visited state came to the edge of the upright window
    (in rad), so a caller can tell an outcome that rounding could flip.
    """
    p = pendulum
    w = np.asarray(actor_theta, np.float64)
    theta, theta_dot = np.pi + float(start_phi), 0.0
    margin = np.inf
    for step in range(int(max_steps)):
        phi = (theta - np.pi + np.pi) % (2 * np.pi) - np.pi
        feats = rbf(np.array([phi, theta_dot]), centres, widths)
        u = float(np.clip(w @ np.append(feats / feats.sum(), 1.0), -p.max_torque, p.max_torque))
        theta_dot = theta_dot + (3.0 * p.g / (2.0 * p.l) * np.sin(theta) + 3.0 / (p.m * p.l**2) * u) * p.dt
        theta_dot = float(np.clip(theta_dot, -p.max_speed, p.max_speed))
        theta = theta + theta_dot * p.dt
        off = abs((theta + np.pi) % (2 * np.pi) - np.pi) - p.upright_tol
        margin = min(margin, abs(off))
        if off <= 0:
            return step + 1, True, margin
    return int(max_steps), False, margin
