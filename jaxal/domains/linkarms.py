"""Link-arms domain internals: 2-link expert, 3-link agent (paper sec. IV-B, Table IV, Figs. 3-4).

Everything here is built once, in float64 NumPy, when the domain is built (docs/design.md 4.2): state enumeration,
forward kinematics, the forbidden-state test, the next-state tables over allowed states, the 48 paired
samples and the goal conditions. The result is a ``LinkArmsParams`` pytree of jnp arrays that the engine
wraps into a ``jaxal.domains.base.Domain``. Plot helpers for Figs. 3 and 4 take plain NumPy arrays.

Conventions (docs/design.md 4.2):
- Angles are ABSOLUTE link orientations (not joint angles), in ``N_BINS`` = 16 bins of 2 pi / 16, wrapping.
- A state is a tuple of bin indices, link 1 (at the base) first; its full index is the mixed-radix-16
  number with link 1 most significant (``np.ravel_multi_index``). The MDP tables use only allowed states,
  re-indexed 0..S_allowed-1 in increasing full index.
- An action moves each link by -1, 0 or +1 bin; its index is the mixed-radix-3 number of (delta + 1), link 1
  most significant, so the all-stay action is (3^n - 1) / 2: ``EXPERT_STAY`` = 4, ``AGENT_STAY`` = 13.
- Features are the end points of all links, flattened (x1, y1, x2, y2, ...): expert 4-d, agent 6-d.
"""

from __future__ import annotations

import functools
import os
import string
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxal import rules
from jaxal.config import ConfigError, Settings, validate_common
from jaxal.core import features, mce, mdp, metrics
from jaxal.domains import tabular
from jaxal.domains.base import Domain, DomainSpec, PaperRef, TableSpec
from jaxal.io import new_figure, save_figure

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

# Goal conditions (sec. IV-B 2): expert reward 1 at these absolute link angles.
CONDITION_LABELS = ("(pi/2, pi/2)", "(pi/4, pi/2)")
CONDITION_HAS_TRUTH = (True, False)
EXPERT_GOAL_ANGLES = ((np.pi / 2, np.pi / 2), (np.pi / 4, np.pi / 2))
# Condition b) has no agent ground truth (None -> index -1 in the params).
AGENT_GOAL_ANGLES = ((np.pi / 2, np.pi / 2, np.pi / 2), None)
AGENT_INIT_ANGLES = (-np.pi / 2, -np.pi / 2, -np.pi / 2)

# Fig. 3: expert relative bend beta of the three basic postures, in bins (0, +pi/2, -pi/2); the agent spreads
# beta as beta/2 over each of its two joints. Colours follow the order of the basic postures.
BASIC_BENDS = (0, N_BINS // 4, -(N_BINS // 4))
POSTURE_COLOURS = ("blue", "red", "black")
N_PAIRS = len(BASIC_BENDS) * N_BINS  # 48


class LinkArmsParams(NamedTuple):
    """Arrays of the link-arms domain (sec. IV-B); indices refer to ALLOWED states unless said otherwise.

    Static facts (stay actions, labels) are module constants, so that no Python int becomes a traced leaf.
    """

    agent_next: jax.Array  # [S_agent, 27] int32, next allowed agent state per action
    agent_states: jax.Array  # [S_agent, 3] int32, bin index of each link
    agent_features: jax.Array  # [S_agent, 6] float32, end points (x1, y1, x2, y2, x3, y3)
    expert_next: jax.Array  # [S_expert, 9] int32
    expert_states: jax.Array  # [S_expert, 2] int32
    expert_features: jax.Array  # [S_expert, 4] float32, end points (x1, y1, x2, y2)
    expert_goal: jax.Array  # [C] int32, expert goal state per condition (C = 2 in the paper)
    agent_goal: jax.Array  # [C] int32, true agent goal per condition, -1 where there is none (b)
    agent_init: jax.Array  # [] int32, agent initial state for evaluation, (-pi/2, -pi/2, -pi/2)
    pair_x: jax.Array  # [48, 4] float32, expert features of the paired samples (Fig. 3, left)
    pair_y: jax.Array  # [48, 6] float32, agent features of the paired samples (Fig. 3, right)
    pair_expert: jax.Array  # [48] int32, expert state of each pair
    pair_agent: jax.Array  # [48] int32, agent state of each pair
    pair_posture: jax.Array  # [48] int32, basic posture 0/1/2 (bend 0, +pi/2, -pi/2) of each pair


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


# ---------------------------------------------------------------------------------------------------------
# Transition tables


def _swings_through_fold(bins, new_bins) -> np.ndarray:
    # A relative bend of +7 -> -7 bins (7 <-> 9 mod 16) skips the forbidden fold at 8 in one step, which would
    # pass two adjacent links through each other although both end states are allowed.
    rel_old = np.mod(np.diff(bins, axis=-1), N_BINS)
    rel_new = np.mod(np.diff(new_bins, axis=-1), N_BINS)
    lo, hi = FOLD_BINS - 1, FOLD_BINS + 1
    return np.any(((rel_old == lo) & (rel_new == hi)) | ((rel_old == hi) & (rel_new == lo)), axis=-1)


def raw_next_table(n_links: int, forbidden_mask: np.ndarray | None = None) -> np.ndarray:
    """Next full-state index for every full state and action, int64 [16^n, 3^n] (sec. IV-B moves).

    A move into a forbidden state, or one swinging a joint through the fold, leaves the arm where it is.
    Rows of forbidden states are self-loops (they are dropped when re-indexing).
    """
    if forbidden_mask is None:
        forbidden_mask = forbidden(all_states(n_links))
    states = all_states(n_links)  # [S, n]
    new_bins = np.mod(states[:, None, :] + action_deltas(n_links)[None, :, :], N_BINS)  # [S, A, n]
    new_idx = state_index(new_bins)
    blocked = forbidden_mask[new_idx] | _swings_through_fold(states[:, None, :], new_bins)
    blocked |= forbidden_mask[:, None]
    own = np.arange(states.shape[0])[:, None]
    return np.where(blocked, own, new_idx)


class ArmTables(NamedTuple):
    """Allowed-state MDP of one arm (NumPy, build time)."""

    allowed: np.ndarray  # [S_allowed] int64, full index of each allowed state (increasing)
    full_to_allowed: np.ndarray  # [16^n] int64, allowed index of each full state, -1 if forbidden
    states: np.ndarray  # [S_allowed, n] int64 bins
    features: np.ndarray  # [S_allowed, 2n] float64
    next_state: np.ndarray  # [S_allowed, 3^n] int64, allowed indices


def arm_tables(n_links: int) -> ArmTables:
    """Forbidden set, raw table and its re-indexing onto allowed states, for an arm of ``n_links`` links."""
    states = all_states(n_links)
    bad = forbidden(states)
    raw = raw_next_table(n_links, bad)
    allowed = np.flatnonzero(~bad)
    full_to_allowed = np.full(states.shape[0], -1, dtype=np.int64)
    full_to_allowed[allowed] = np.arange(allowed.size)
    nxt = full_to_allowed[raw[allowed]]
    return ArmTables(allowed, full_to_allowed, states[allowed], features_from_bins(states[allowed]), nxt)


# ---------------------------------------------------------------------------------------------------------
# Paired samples and goals


def basic_pair_bins() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bins of the 48 paired postures (Fig. 3), posture-major: pair p * 16 + a has base angle a.

    Expert (a, a + beta), agent (a, a + beta / 2, a + beta) for beta in ``BASIC_BENDS``.
    Returns (expert bins [48, 2], agent bins [48, 3], posture [48]).
    """
    expert, agent, posture = [], [], []
    for p, beta in enumerate(BASIC_BENDS):
        for a in range(N_BINS):
            expert.append((a, a + beta))
            agent.append((a, a + beta // 2, a + beta))
            posture.append(p)
    return np.mod(expert, N_BINS), np.mod(agent, N_BINS), np.asarray(posture)


def _allowed_index(tables: ArmTables, angles) -> int:
    idx = int(tables.full_to_allowed[state_index(angle_to_bin(angles))])
    if idx < 0:
        raise ValueError(f"posture {angles} is a forbidden state")
    return idx


@functools.cache
def build_tables() -> tuple[ArmTables, ArmTables]:
    """(expert tables, agent tables) in NumPy float64 / int64, built once."""
    return arm_tables(EXPERT_LINKS), arm_tables(AGENT_LINKS)


@functools.cache
def build_params(
    expert_goals: tuple = EXPERT_GOAL_ANGLES,
    agent_goals: tuple = AGENT_GOAL_ANGLES,
    agent_init: tuple = AGENT_INIT_ANGLES,
) -> LinkArmsParams:
    """Build the link-arms domain's arrays once (sec. IV-B); see ``LinkArmsParams`` for the fields.

    Goals and the initial posture are absolute link angles in radians (hashable tuples; ``None`` for a
    condition without an agent ground truth); the defaults are the paper's conditions a) and b).
    """
    ex, ag = build_tables()
    pe_bins, pa_bins, posture = basic_pair_bins()
    pair_expert = ex.full_to_allowed[state_index(pe_bins)]
    pair_agent = ag.full_to_allowed[state_index(pa_bins)]
    if np.any(pair_expert < 0) or np.any(pair_agent < 0):
        raise ValueError("a paired posture is a forbidden state")
    expert_goal = [_allowed_index(ex, g) for g in expert_goals]
    agent_goal = [-1 if g is None else _allowed_index(ag, g) for g in agent_goals]
    i32 = functools.partial(jnp.asarray, dtype=jnp.int32)
    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    return LinkArmsParams(
        agent_next=i32(ag.next_state),
        agent_states=i32(ag.states),
        agent_features=f32(ag.features),
        expert_next=i32(ex.next_state),
        expert_states=i32(ex.states),
        expert_features=f32(ex.features),
        expert_goal=i32(expert_goal),
        agent_goal=i32(agent_goal),
        agent_init=i32(_allowed_index(ag, agent_init)),
        pair_x=f32(ex.features[pair_expert]),
        pair_y=f32(ag.features[pair_agent]),
        pair_expert=i32(pair_expert),
        pair_agent=i32(pair_agent),
        pair_posture=i32(posture),
    )


def paired_samples(params: LinkArmsParams, key: jax.Array, n_max: int) -> tuple[jax.Array, jax.Array]:
    """The 48 paired samples (x^c [n, 4], y^c [n, 6]) of Fig. 3, in a random order given by ``key``.

    A random permutation, so any prefix is a random subset without replacement. There are only 48 pairs:
    ``n_max`` (a static Python int) truncates to the first ``min(n_max, 48)``; beyond 48 it is ignored.
    """
    n = min(int(n_max), params.pair_x.shape[0])
    perm = jax.random.permutation(key, jnp.arange(params.pair_x.shape[0], dtype=jnp.int32))[:n]
    return params.pair_x[perm], params.pair_y[perm]


# ---------------------------------------------------------------------------------------------------------
# Figures


def _draw_arm(ax, angles, **kw):
    pts = np.concatenate([np.zeros((1, 2)), end_points(np.asarray(angles, dtype=np.float64))], axis=0)
    ax.plot(pts[:, 0], pts[:, 1], "-o", markersize=3, **kw)


def _draw_arm_points(ax, features, **kw):
    pts = np.concatenate([np.zeros((1, 2)), np.asarray(features, dtype=np.float64).reshape(-1, 2)], axis=0)
    ax.plot(pts[:, 0], pts[:, 1], "-o", markersize=3, **kw)


POSTURE_NAMES = ("straight (bend 0)", "bent +90 deg", "bent -90 deg")  # BASIC_BENDS, in POSTURE_COLOURS


def _figure(ncols: int, height: float = 4.5):
    fig = new_figure(figsize=(4.5 * ncols, height), layout="constrained")
    return fig, fig.subplots(1, ncols, squeeze=False)


def _arm_axes(ax, reach: float) -> None:
    ax.set_aspect("equal")
    ax.set_xlim(-reach - 0.3, reach + 0.3)
    ax.set_ylim(-reach - 0.3, reach + 0.3)
    ax.set_xlabel("x [link lengths]")
    ax.set_ylabel("y [link lengths]")
    ax.grid(True, linewidth=0.3)


def plot_pairs(path, pairs, posture=None) -> None:
    """Fig. 3: the paired samples, expert postures left, agent postures right, coloured by basic posture.

    ``pairs`` = (x [N, 4], y [N, 6]) NumPy features; ``posture`` [N] in {0, 1, 2} (default: the canonical
    posture-major order of ``LinkArmsParams.pair_x``, i.e. index // 16).
    """
    x, y = (np.asarray(v, dtype=np.float64) for v in pairs)
    posture = np.arange(x.shape[0]) // N_BINS if posture is None else np.asarray(posture)
    from matplotlib.lines import Line2D

    fig, axes = _figure(2, 5.0)
    panels = ((axes[0, 0], x, "expert (2 links)", 2), (axes[0, 1], y, "agent (3 links)", 3))
    for ax, feats, title, reach in panels:
        for f, p in zip(feats, posture, strict=True):
            colour = POSTURE_COLOURS[int(p) % len(POSTURE_COLOURS)]
            _draw_arm_points(ax, f, color=colour, linewidth=1, alpha=0.8)
        ax.set_title(title)
        _arm_axes(ax, reach)
    present = sorted({int(p) % len(POSTURE_COLOURS) for p in posture})
    handles = [Line2D([], [], color=POSTURE_COLOURS[p], marker="o", markersize=3, label=POSTURE_NAMES[p])
               for p in present]
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=8,
               title=f"basic posture of each pair, rotated through {N_BINS} angles (agent: the bend spread evenly)",
               title_fontsize=8)
    fig.suptitle(f"Fig. 3: the {x.shape[0]} paired samples")
    save_figure(fig, path, tight=False)


def plot_postures(path, expert_angles, agent_init_angles, agent_mean_angles, agent_all_angles=None,
                  title: str | None = None) -> None:
    """Fig. 4: expert terminal posture (black), agent initial (red) and mean terminal (blue) posture.

    Angles are absolute link angles in radians: expert [2], agent [3]; ``agent_all_angles`` [R, 3] optionally
    adds each repetition's terminal posture as faint blue lines behind the mean.
    """
    fig, axes = _figure(1)
    ax = axes[0, 0]
    if title:
        ax.set_title(title, fontsize=9)
    if agent_all_angles is not None:
        for a in np.asarray(agent_all_angles):
            _draw_arm(ax, a, color="blue", alpha=0.15, linewidth=1)
    _draw_arm(ax, expert_angles, color="black", linewidth=2, label="expert terminal")
    _draw_arm(ax, agent_init_angles, color="red", linewidth=2, label="agent initial")
    _draw_arm(ax, agent_mean_angles, color="blue", linewidth=2, label="agent mean terminal")
    _arm_axes(ax, 3.0)
    ax.legend(loc="lower right", fontsize=8)
    save_figure(fig, path, tight=False)


# ---------------------------------------------------------------------------------------------------------
# The Domain (jaxal.domains.base): Config, validate, build, tables, figures

LATTICE_DEG = 360.0 / N_BINS  # 22.5 degrees between neighbouring angles
HALF_BIN = BIN_WIDTH / 2.0  # 11.25 degrees: "points where the expert does" (docs/design.md 4.2)
# A float32 direction error exactly at half a bin still counts as within it.
DIRECTION_TOL = 1e-5
END_METRICS = ("end1_x", "end1_y", "end2_x", "end2_y", "end3_x", "end3_y")
END_LABELS = {f"end{i}_{a}": f"{o} {a}" for i, o in ((1, "1st"), (2, "2nd"), (3, "3rd")) for a in "xy"}


@dataclass(frozen=True)
class Config:
    """``domain.*`` keys of the link arms (configs/domain/linkarms.yaml). Angles in degrees, absolute link
    orientations on the 16-bin lattice (multiples of 22.5)."""

    name: str = "linkarms"
    # expert reward 1 there, per condition (each an allowed posture on the lattice: validate)
    expert_goals: tuple[Any, ...] = rules.field(
        ((90.0, 90.0), (45.0, 90.0)),
        rules.Rule(lambda v: isinstance(v, tuple | list) and len(v) >= 1, "a non-empty list of expert goals",
                   show=lambda v: v),
        rules.Rule(lambda v: len(v) <= len(string.ascii_lowercase), "at most 26 conditions (a-z)", show=len),
    )
    agent_goals: tuple[Any, ...] = ((90.0, 90.0, 90.0), None)  # true agent goal, null = no ground truth
    agent_init: tuple[float, ...] = (-90.0, -90.0, -90.0)  # start of the evaluation rollout (Table IV)
    n_paired: int = 48  # paired samples, a random subset of the 48 of Fig. 3 when fewer
    n_demos: int = 30
    horizon: int = 50
    # greedy rollout length from agent_init (2 x horizon; the terminal state is checked)
    eval_steps: int = rules.field(100, rules.at_least(1))
    visit_counts: bool = True  # REIRL's F as implicit one-hot visit counts (reirl.VisitCounts), else dense


class ArmsParams(NamedTuple):
    """Arrays of the link-arms Domain: the tables plus what depends on the goals and gamma."""

    arms: LinkArmsParams
    expert_opt_mask: jax.Array  # [C, S_expert, 9] bool, optimal expert actions (uniform tie-breaking)
    agent_opt_mask: jax.Array  # [C, S_agent, 27] bool, optimal agent actions; all True without a truth
    expert_direction: jax.Array  # [C] float32, direction atan2(y, x) of the expert goal's tip
    psi_table: jax.Array  # [S_agent, K] reward features of every agent state; [0] for onehot (psi = I)


def condition_labels(n: int) -> tuple[str, ...]:
    """Conditions are named a), b), ... as in sec. IV-B 2."""
    return tuple(string.ascii_lowercase[i] for i in range(n))


def _radians(angles):
    return None if angles is None else tuple(float(np.deg2rad(float(a))) for a in angles)


def _degrees_text(angles) -> str:
    return "(" + ", ".join(f"{float(a):g}" for a in angles) + ")"


def _check_posture(key: str, angles, n_links: int, tables: ArmTables, none_ok: bool = False) -> None:
    if angles is None and none_ok:
        return
    what = f"{n_links} absolute link angles in degrees, multiples of {LATTICE_DEG:g}" + (", or null" if none_ok else "")
    value = list(angles) if isinstance(angles, tuple | list) else angles
    if not isinstance(angles, tuple | list) or len(angles) != n_links:
        raise ConfigError(key, value, what)
    for a in angles:
        if isinstance(a, bool) or not isinstance(a, int | float) or not np.isfinite(a):
            raise ConfigError(key, value, what)
        q = float(a) / LATTICE_DEG
        if abs(q - round(q)) > 1e-9:
            raise ConfigError(key, value, what)
    idx = tables.full_to_allowed[state_index(angle_to_bin(np.deg2rad(np.asarray(angles, np.float64))))]
    if idx < 0:
        raise ConfigError(key, value, "an allowed posture (links neither folded back nor crossing)")


def validate(s: Settings) -> None:
    """Link-arms cross-field rules on top of ``validate_common`` (which checks its Config's field rules): at most
    48 pairs, one agent goal per expert goal, goals and the initial posture allowed postures on the angle lattice."""
    d = s.domain
    sweep = s.experiment.sweep.n_paired
    validate_common(s, max(sweep) if sweep else d.n_paired, d.n_demos, d.horizon)
    for n in sweep or (d.n_paired,):
        if n > N_PAIRS:
            key = "experiment.sweep.n_paired" if sweep else "domain.n_paired"
            raise ConfigError(key, n, f"at most {N_PAIRS} (3 basic postures x 16 base angles, Fig. 3)")
    ex, ag = build_tables()
    if not isinstance(d.agent_goals, tuple | list) or len(d.agent_goals) != len(d.expert_goals):
        raise ConfigError(
            "domain.agent_goals",
            list(d.agent_goals) if isinstance(d.agent_goals, tuple | list) else d.agent_goals,
            f"one entry per expert goal ({len(d.expert_goals)}): 3 angles or null",
        )
    for g in d.expert_goals:
        _check_posture("domain.expert_goals", g, EXPERT_LINKS, ex)
    for g in d.agent_goals:
        _check_posture("domain.agent_goals", g, AGENT_LINKS, ag, none_ok=True)
    _check_posture("domain.agent_init", d.agent_init, AGENT_LINKS, ag)


def build_domain_params(s: Settings) -> ArmsParams:
    """Tables (cached), optimal expert and agent policies per condition, and psi over the agent states."""
    d = s.domain
    arms = build_params(
        tuple(_radians(g) for g in d.expert_goals), tuple(_radians(g) for g in d.agent_goals), _radians(d.agent_init)
    )
    gamma = jnp.asarray(s.reirl.gamma, jnp.float32)
    # Optimal actions; where a condition has no agent ground truth (agent_goal = -1) every action.
    ex_mask, _ = tabular.optimal_masks(arms.expert_next, arms.expert_goal, gamma, s.vi.n_sweeps)
    ag_mask, _ = tabular.optimal_masks(arms.agent_next, arms.agent_goal, gamma, s.vi.n_sweeps)
    tips = features_from_bins(angle_to_bin(np.deg2rad(np.asarray(d.expert_goals, np.float64))))
    direction = jnp.asarray(end_effector_direction(tips), jnp.float32)
    kind = s.features.kind
    fmap = feature_map(arms, s.features.rbf_width)
    if kind == "onehot":
        psi_table = jnp.zeros((0,), jnp.float32)
    else:
        psi_table = jax.vmap(lambda y: features.psi(kind, fmap, y))(arms.agent_features)
    return ArmsParams(arms, ex_mask, ag_mask, direction, psi_table)


def feature_map(arms: LinkArmsParams, rbf_width: float) -> features.FeatureMap:
    """psi over the agent arm: onehot over the 3344 allowed states (docs/design.md 3.2), rbf bumps centred on them."""
    return features.FeatureMap(arms.agent_features, jnp.asarray(rbf_width, jnp.float32))


def build(s: Settings) -> Domain:
    """The link arms as a ``Domain`` (sec. IV-B; docs/design.md 4.2)."""
    d = s.domain
    kind = s.features.kind
    params = build_domain_params(s)
    fmap = feature_map(params.arms, s.features.rbf_width)
    n_sweeps, eval_steps = s.vi.n_sweeps, d.eval_steps

    def _paired_samples(p: ArmsParams, key, n_max):
        return paired_samples(p.arms, key, n_max)

    def tables(p: ArmsParams) -> tabular.TabularTables:
        # The expert's goal is absorbing (only "stay" and moves blocked back onto the goal are optimal there), so
        # the demonstrations pad themselves. "optimal" where a condition has no agent ground truth (b) is the
        # uniform random policy: harmless, and the report leaves Optimal out of such conditions
        # (condition_has_truth).
        a = p.arms
        return tabular.TabularTables(a.expert_next, a.expert_features, p.expert_opt_mask, a.agent_next,
                                     p.agent_opt_mask, p.psi_table)

    def evaluate(p: ArmsParams, c, theta, theta_half, gamma):
        a = p.arms
        reward = theta if kind == "onehot" else p.psi_table @ theta
        reward_half = theta_half if kind == "onehot" else p.psi_table @ theta_half
        ties = metrics.argmax_ties(reward)
        policy, residual, vi_sweeps = tabular.greedy_solution(a.agent_next, reward, gamma, n_sweeps, s.vi.tol,
                                                              AGENT_STAY)
        successor = mdp.policy_successor(a.agent_next, policy)
        final = mdp.rollout(successor, a.agent_init, eval_steps)
        ends = a.agent_features[final]
        error = jnp.abs(wrap_angle(end_effector_direction(ends) - p.expert_direction[c]))
        goal = a.agent_goal[c]
        out = {name: ends[i] for i, name in enumerate(END_METRICS)}
        out.update(
            direction_match=(error <= HALF_BIN + DIRECTION_TOL).astype(reward.dtype),
            direction_error_deg=jnp.rad2deg(error),
            goal_reached=jnp.where(goal >= 0, (final == goal).astype(reward.dtype), jnp.nan),
            terminal_fixed=successor[final] == final,
            terminal_at_argmax=ties[final],
            constant_reward=jnp.all(ties),
            argmax_stable=jnp.all(ties == metrics.argmax_ties(reward_half)),
            vi_residual=residual,
            vi_sweeps=vi_sweeps,
            R_hat=reward,  # learned outputs (artifacts.npz), not metrics
            greedy_policy=policy,
        )
        return out

    def tabular_model(p: ArmsParams):
        # Demonstrations start uniformly over the agent's postures and count ``horizon`` states (tabular.py).
        return mce.deterministic_model(p.arms.agent_next, None if kind == "onehot" else p.psi_table), d.horizon

    return Domain(
        name="linkarms",
        condition_labels=condition_labels(len(d.expert_goals)),
        condition_has_truth=tuple(g is not None for g in d.agent_goals),
        feature_kind=kind,
        feature_map=fmap,
        params=params,
        paired_samples=_paired_samples,
        evaluate=evaluate,
        **tabular.demonstration_functions(tables, n_demos=d.n_demos, horizon=d.horizon, n_samples=s.reirl.n_samples,
                                          kind=kind, implicit=d.visit_counts),
        tabular_model=tabular_model,
    )


def _conditions_text(s: Settings) -> str:
    d = s.domain
    goals = "; ".join(f"{c}) {_degrees_text(g)}" for c, g in zip(condition_labels(len(d.expert_goals)),
                                                                   d.expert_goals, strict=True))
    return f"expert goal {goals} deg"


# The paper's Table IV (sec. IV-B 2): condition a), expert goal (90, 90) deg, rolled out from (-90, -90, -90) deg.
PAPER_GOAL_A = (90.0, 90.0)
PAPER_INIT = (-90.0, -90.0, -90.0)
NOTE_ENDS = ("condition a's goal, the straight-up arm, is itself one of the paired samples, so a mapping that is "
             "right at the pairs (LSCDE's; LinearRegression is jaxal's addition) leads to Optimal's terminal "
             "state; Random's demonstrations carry no goal, so its end points scatter around the origin. Condition "
             "b has no agent ground truth and no paper values (the paper shows it as Fig. 4).")


def _paper_columns(s: Settings) -> dict:
    """Condition a) when it is the paper's (its expert goal and the rollout's start) -> the paper's column."""
    d = s.domain
    if tuple(float(v) for v in d.agent_init) != PAPER_INIT:
        return {}
    labels = condition_labels(len(d.expert_goals))
    return {lab: "a" for lab, g in zip(labels, d.expert_goals, strict=True)
            if tuple(float(v) for v in g) == PAPER_GOAL_A}


def tables(s: Settings) -> list:
    """Table IV (end points of each link after the greedy rollout, beside the paper's for condition a) and the
    direction share of condition b."""
    init = _degrees_text(s.domain.agent_init)
    return [
        TableSpec(
            "table4",
            f"Table IV: end-point position of each link, greedy policy from {init} deg ({_conditions_text(s)})",
            END_METRICS,
            END_LABELS,
            2,
            paper=PaperRef("IV", _paper_columns(s)),
            note=NOTE_ENDS,
        ),
        TableSpec(
            "table4_direction",
            f"End-effector direction within half a bin ({np.rad2deg(HALF_BIN):g} deg) of the expert's: share of "
            "repetitions (match), and the absolute direction error [deg]",
            ("direction_match", "direction_error_deg"),
            {"direction_match": "match", "direction_error_deg": "error"},
            2,
            note="jaxal's measure of Fig. 4 (condition b), which the paper judges by eye: 1 means the agent's tip "
                 "points where the expert's does in every repetition.",
        ),
    ]


def figure_condition(domain: Domain) -> int:
    """Fig. 4 shows the first condition without an agent ground truth (b), else the last one."""
    missing = [i for i, t in enumerate(domain.condition_has_truth) if not t]
    return missing[0] if missing else len(domain.condition_has_truth) - 1


def terminal_angles(res, ci: int, mi: int, si: int = -1) -> np.ndarray:
    """Absolute link angles [R, 3] of each repetition's terminal posture (from the end points)."""
    ends = np.stack([np.asarray(res.metrics[m][ci, mi, si], np.float64) for m in END_METRICS], axis=-1)
    return angles_from_features(ends)


def figures(res, domain: Domain, s: Settings, out_dir: str) -> None:
    """Fig. 3 (the paired samples) and Fig. 4 (condition b: expert terminal posture black, agent initial red,
    agent mean terminal posture blue, the circular mean of each link's angle over the repetitions)."""
    arms = domain.params.arms
    ext = s.experiment.figure_format
    plot_pairs(os.path.join(out_dir, f"fig3_pairs.{ext}"), (np.asarray(arms.pair_x), np.asarray(arms.pair_y)),
               np.asarray(arms.pair_posture))
    methods = list(s.experiment.methods)
    mi = methods.index("Proposed") if "Proposed" in methods else 0
    ci = figure_condition(domain)
    angles = terminal_angles(res, ci, mi)
    share = float(np.mean(res.metrics["direction_match"][ci, mi, -1]))
    goal = s.domain.expert_goals[ci]
    title = (
        f"Fig. 4, condition {domain.condition_labels[ci]}): expert goal {_degrees_text(goal)} deg\n"
        f"{methods[mi]}: circular mean of {angles.shape[0]} repetitions (faint: each)\n"
        f"tip direction within {np.rad2deg(HALF_BIN):g} deg of the expert's: {share:.0%}"
    )
    plot_postures(os.path.join(out_dir, f"fig4_posture.{ext}"), np.deg2rad(np.asarray(goal, float)),
                np.deg2rad(np.asarray(s.domain.agent_init, float)), circular_mean(angles, axis=0),
                agent_all_angles=angles, title=title)


SPEC = DomainSpec(name="linkarms", Config=Config, validate=validate, build=build, tables=tables, figures=figures)
