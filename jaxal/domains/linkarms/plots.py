"""The link arms' figures (paper Figs. 3-4): the paired samples and condition b's terminal posture.

The drawing helpers take plain NumPy arrays; ``figures`` reads the engine's results and the domain's params.
"""

from __future__ import annotations

import os

import numpy as np

from jaxal.config import Settings
from jaxal.domains.base import Domain
from jaxal.domains.linkarms.config import degrees_text
from jaxal.domains.linkarms.domain import END_METRICS, HALF_BIN
from jaxal.domains.linkarms.geometry import N_BINS, angles_from_features, circular_mean, end_points
from jaxal.io import new_figure, save_figure

# Colours and names of the basic postures of Fig. 3, in the order of ``pairs.BASIC_BENDS``.
POSTURE_COLOURS = ("blue", "red", "black")
POSTURE_NAMES = ("straight (bend 0)", "bent +90 deg", "bent -90 deg")


def _draw_arm(ax, angles, **kw):
    pts = np.concatenate([np.zeros((1, 2)), end_points(np.asarray(angles, dtype=np.float64))], axis=0)
    ax.plot(pts[:, 0], pts[:, 1], "-o", markersize=3, **kw)


def _draw_arm_points(ax, features, **kw):
    pts = np.concatenate([np.zeros((1, 2)), np.asarray(features, dtype=np.float64).reshape(-1, 2)], axis=0)
    ax.plot(pts[:, 0], pts[:, 1], "-o", markersize=3, **kw)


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
    posture-major order of ``ArmsParams.pair_x``, i.e. index // 16).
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
    arms = domain.params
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
        f"Fig. 4, condition {domain.condition_labels[ci]}): expert goal {degrees_text(goal)} deg\n"
        f"{methods[mi]}: circular mean of {angles.shape[0]} repetitions (faint: each)\n"
        f"tip direction within {np.rad2deg(HALF_BIN):g} deg of the expert's: {share:.0%}"
    )
    plot_postures(os.path.join(out_dir, f"fig4_posture.{ext}"), np.deg2rad(np.asarray(goal, float)),
                  np.deg2rad(np.asarray(s.domain.agent_init, float)), circular_mean(angles, axis=0),
                  agent_all_angles=angles, title=title)
