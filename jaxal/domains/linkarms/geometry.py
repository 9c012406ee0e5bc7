"""The arms' geometry (paper sec. IV-B): the angle lattice, state and action indices, forward kinematics of the
2-link expert and the 3-link agent, and the forbidden-state test ("jointed links conflict").

Everything here is float64 NumPy at build time; the kinematics and the angle helpers also take jnp arrays, so
the evaluation and the figures share them. Conventions (docs/design.md 4.2):
- Angles are ABSOLUTE link orientations (not joint angles), in ``N_BINS`` = 16 bins of 2 pi / 16, wrapping.
- A state is a tuple of bin indices, link 1 (at the base) first; its full index is the mixed-radix-16
  number with link 1 most significant (``np.ravel_multi_index``).
- An action moves each link by -1, 0 or +1 bin; its index is the mixed-radix-3 number of (delta + 1), link 1
  most significant, so the all-stay action is (3^n - 1) / 2: ``EXPERT_STAY`` = 4, ``AGENT_STAY`` = 13.
- Features are the end points of all links, flattened (x1, y1, x2, y2, ...): expert 4-d, agent 6-d.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

N_BINS = 16
BIN_WIDTH = 2.0 * np.pi / N_BINS
EXPERT_LINKS = 2
AGENT_LINKS = 3
# Closed segments with a tolerance, so touching counts as a conflict and the count does not depend on
# rounding (docs/design.md 4.2: 721 vs 723 forbidden in float64 vs float32 without it).
INTERSECT_TOL = 1e-6
FOLD_BINS = N_BINS // 2


def stay_action(n_links: int) -> int:
    """Index of the all-stay action for an arm of ``n_links`` links: all digits equal to 1 in radix 3."""
    return (3**n_links - 1) // 2


EXPERT_STAY = stay_action(EXPERT_LINKS)  # 4
AGENT_STAY = stay_action(AGENT_LINKS)  # 13


# ---------------------------------------------------------------------------------------------------------
# Angles, bins, state indices


def angle_to_bin(angle) -> np.ndarray:
    """Bin index round(a / (2 pi / 16)) mod 16 of absolute angle(s) ``a`` (sec. IV-B: 16 bins per link)."""
    return np.mod(np.rint(np.asarray(angle, dtype=np.float64) / BIN_WIDTH), N_BINS).astype(np.int64)


def bin_to_angle(bins) -> np.ndarray:
    """Angle in [0, 2 pi) of bin index(es)."""
    return np.mod(np.asarray(bins), N_BINS) * BIN_WIDTH


def all_states(n_links: int) -> np.ndarray:
    """Bins of every state, [16^n, n], row i being the state with full index i (link 1 most significant)."""
    grids = np.meshgrid(*([np.arange(N_BINS)] * n_links), indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=-1)


def state_index(bins) -> np.ndarray:
    """Full (mixed radix 16) index of state(s) ``bins`` [..., n]; bins are taken mod 16."""
    bins = np.mod(np.asarray(bins), N_BINS)
    n = bins.shape[-1]
    weights = N_BINS ** np.arange(n - 1, -1, -1)
    return (bins * weights).sum(axis=-1)


def action_deltas(n_links: int) -> np.ndarray:
    """Per-link bin moves of every action, [3^n, n] in {-1, 0, +1}; row ``stay_action(n)`` is all zeros."""
    grids = np.meshgrid(*([np.arange(3)] * n_links), indexing="ij")
    return np.stack([g.ravel() for g in grids], axis=-1) - 1


# ---------------------------------------------------------------------------------------------------------
# Kinematics


def end_points(angles):
    """End point of every link of unit length for absolute link angles [..., n] -> [..., n, 2] (sec. IV-B).

    Works on NumPy or jnp arrays; the same code serves 2 and 3 links.
    """
    xp = jnp if isinstance(angles, jax.Array) else np
    angles = xp.asarray(angles)
    steps = xp.stack([xp.cos(angles), xp.sin(angles)], axis=-1)
    return xp.cumsum(steps, axis=-2)


def features_from_angles(angles):
    """Features of sec. IV-B: end points of all links, flat (x1, y1, x2, y2, ...): [..., n] -> [..., 2n]."""
    pts = end_points(angles)
    return pts.reshape(pts.shape[:-2] + (2 * pts.shape[-2],))


def features_from_bins(bins) -> np.ndarray:
    """Features of state(s) given as bin indices [..., n] -> float64 [..., 2n]."""
    f = features_from_angles(bin_to_angle(np.asarray(bins)).astype(np.float64))
    # cos(pi/2) = 6e-17: snap rounding residue to 0 so tables show 0.00, never -0.00.
    return np.where(np.abs(f) < 1e-12, 0.0, f)


def angles_from_features(features):
    """Absolute link angles in (-pi, pi] recovered from features [..., 2n] (e.g. LSCDE means, for Fig. 4)."""
    xp = jnp if isinstance(features, jax.Array) else np
    pts = features.reshape(features.shape[:-1] + (features.shape[-1] // 2, 2))
    prev = xp.concatenate([xp.zeros_like(pts[..., :1, :]), pts[..., :-1, :]], axis=-2)
    d = pts - prev
    return xp.arctan2(d[..., 1], d[..., 0])


def circular_mean(angles, axis=0):
    """Circular mean atan2(mean sin, mean cos) in (-pi, pi] along ``axis`` (Fig. 4: mean terminal posture).

    Plain averaging of angles would put the mean of 350 and 10 degrees at 180; the circular mean puts it at 0.
    """
    xp = jnp if isinstance(angles, jax.Array) else np
    return xp.arctan2(xp.mean(xp.sin(angles), axis=axis), xp.mean(xp.cos(angles), axis=axis))


def wrap_angle(angle):
    """Angle wrapped into [-pi, pi), e.g. a difference of two directions."""
    xp = jnp if isinstance(angle, jax.Array) else np
    return xp.mod(angle + np.pi, 2 * np.pi) - np.pi


def end_effector_direction(features):
    """Direction atan2(y, x) of the arm's tip seen from the base, from features [..., 2n] (condition b)."""
    xp = jnp if isinstance(features, jax.Array) else np
    return xp.arctan2(features[..., -1], features[..., -2])


# ---------------------------------------------------------------------------------------------------------
# Forbidden states (computed once, float64)


def _point_segment_distance(p, a, b):
    ab = b - a
    denom = np.maximum(np.sum(ab * ab, axis=-1), np.finfo(np.float64).tiny)
    t = np.clip(np.sum((p - a) * ab, axis=-1) / denom, 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def segments_intersect(p1, p2, q1, q2, tol: float = INTERSECT_TOL) -> np.ndarray:
    """Whether closed segments [p1, p2] and [q1, q2] meet within distance ``tol`` (points [..., 2], float64).

    The distance between two segments is 0 when they cross properly, and otherwise the smallest distance from
    an end point of one to the other segment; touching at an end point or collinear overlap gives 0, so it
    counts as a conflict (docs/design.md 4.2).
    """
    p1, p2, q1, q2 = (np.asarray(v, dtype=np.float64) for v in (p1, p2, q1, q2))

    def cross(o, a, b):
        oa, ob = a - o, b - o
        return oa[..., 0] * ob[..., 1] - oa[..., 1] * ob[..., 0]

    d1, d2 = cross(p1, p2, q1), cross(p1, p2, q2)
    d3, d4 = cross(q1, q2, p1), cross(q1, q2, p2)
    proper = (d1 * d2 < 0) & (d3 * d4 < 0)
    dist = np.minimum(
        np.minimum(_point_segment_distance(p1, q1, q2), _point_segment_distance(p2, q1, q2)),
        np.minimum(_point_segment_distance(q1, p1, p2), _point_segment_distance(q2, p1, p2)),
    )
    return proper | (dist <= tol)


def folded(bins) -> np.ndarray:
    """Whether any two adjacent links of state(s) ``bins`` [..., n] point in opposite directions (8 bins)."""
    bins = np.asarray(bins)
    rel = np.mod(np.diff(bins, axis=-1), N_BINS)
    return np.any(rel == FOLD_BINS, axis=-1)


def forbidden(bins, tol: float = INTERSECT_TOL) -> np.ndarray:
    """Forbidden-state test of sec. IV-B ("jointed links conflict"), for state(s) ``bins`` [..., n].

    Forbidden: adjacent links folded back, or two non-adjacent links (i, j >= i + 2; the base is the origin)
    intersecting as closed segments within ``tol``. For 2 links only the fold applies; for 3, links 1 and 3.
    """
    bins = np.asarray(bins)
    n = bins.shape[-1]
    pts = end_points(bin_to_angle(bins).astype(np.float64))
    starts = np.concatenate([np.zeros_like(pts[..., :1, :]), pts[..., :-1, :]], axis=-2)
    bad = folded(bins)
    for i in range(n):
        for j in range(i + 2, n):
            seg_i, seg_j = (starts[..., i, :], pts[..., i, :]), (starts[..., j, :], pts[..., j, :])
            bad = bad | segments_intersect(*seg_i, *seg_j, tol=tol)
    return bad
