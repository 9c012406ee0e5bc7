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
