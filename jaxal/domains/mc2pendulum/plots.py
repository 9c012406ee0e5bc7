"""Fig. 5 and its companions: the learning curves, one trial's corresponding points, the estimated rewards.

matplotlib is imported on the first figure (``jaxal.io.new_figure``: Figure objects on the Agg canvas, no pyplot),
so importing the domain never needs it and a caller's backend is left alone.
"""

from __future__ import annotations

import os

import jax.numpy as jnp
import numpy as np

from jaxal import figures as jfig
from jaxal.config import Settings
from jaxal.domains.base import Domain, ForwardRLResult
from jaxal.domains.mc2pendulum.config import METHOD_LABELS
from jaxal.domains.mc2pendulum.lattices import MC2PendulumParams, agent_psi, lattice_rewards
from jaxal.io import new_figure, save_figure

METHOD_COLOURS = {
    "Proposed": "tab:blue",
    "LinearRegression": "tab:red",
    "Proposed (density)": "tab:cyan",
    "Proposed (per-dim)": "tab:purple",
    "Proposed (OT)": "tab:green",
    "Random": "tab:gray",
}


def figure_learning(path: str, moving: np.ndarray, s: Settings, methods, labels) -> None:
    """Fig. 5: steps per episode (moving average), mean line and a +-1 sd band over trials, per method."""
    g = s.domain.dpg
    episodes = np.arange(1, moving.shape[-1] + 1)
    fig = new_figure(figsize=(6.4, 4.0), layout="constrained")
    ax = fig.subplots()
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


def figure_pairs(path: str, data: dict, s: Settings, trial: int = 0) -> None:
    """The two time-normalised trajectories of one trial and its corresponding points."""
    k = s.domain.n_paired
    tau = np.linspace(0.0, 1.0, k)
    panels = [
        ("expert", "x", ("position p", "velocity v"), "mountain car (expert demonstration)"),
        ("agent", "y", ("angle phi from hanging [rad]", "angular velocity [rad/s]"),
         f"pendulum ({s.domain.explore_policy} exploration)"),
    ]
    fig = new_figure(figsize=(13.0, 6.6), layout="constrained")
    axes = fig.subplots(2, 3)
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
            ax.set_xlabel("normalised time")
            if row == 0:
                reached = bool(data[traj_key].reached[trial])
                ax.set_title(title + ("" if reached else " - goal NOT reached"))
                ax.legend(fontsize=7, loc="best")
        ax = axes[col, 2]
        ax.plot(feats[: last + 1, 0], feats[: last + 1, 1], color="0.3", lw=1.0)
        ax.scatter(pts[:, 0], pts[:, 1], c=tau, cmap="viridis", s=12, zorder=3)
        ax.set_xlabel(names[0])
        ax.set_ylabel(names[1])
        ax.set_title(("mountain car" if col == 0 else "pendulum") + " phase plane (colour: normalised time)")
    mode = "drawn once for all trials" if s.domain.pairs == "shared" else "drawn per trial"
    fig.suptitle(f"Corresponding points of trial {trial + 1} ({mode}; exploration policy "
                 f"{s.domain.explore_policy})")
    save_figure(fig, path)


def figure_reward(path: str, params: MC2PendulumParams, theta: np.ndarray, data: dict, methods, labels) -> None:
    """Mean over trials of the normalised estimated reward theta^T psi / max|.| on the pendulum's plane."""
    phis = np.linspace(-np.pi, np.pi, 91)
    dots = np.linspace(-8.0, 8.0, 81)
    grid = np.stack(np.meshgrid(phis, dots, indexing="xy"), axis=-1)  # [81, 91, 2]
    psi = np.asarray(agent_psi(params, jnp.asarray(grid, jnp.float32)), np.float64)  # [81, 91, K]
    scale = np.max(np.abs(np.asarray(lattice_rewards(params, jnp.asarray(theta, jnp.float32)))), axis=-1)
    rewards = []
    for mi in range(len(methods)):
        sc = np.where(scale[mi] > 0, scale[mi], 1.0)
        rewards.append(np.mean(np.einsum("abk,rk->rab", psi, theta[mi]) / sc[:, None, None], axis=0))
    vmin, vmax = jfig.shared_limits(rewards)  # one scale: the panels are compared
    fig = new_figure(figsize=(4.6 * len(methods) + 1.2, 3.9), layout="constrained")
    axes = fig.subplots(1, len(methods), squeeze=False, sharey=True)
    for mi, ax in enumerate(axes[0]):
        im = ax.imshow(rewards[mi], origin="lower", extent=(phis[0], phis[-1], dots[0], dots[-1]), aspect="auto",
                       cmap="viridis", vmin=vmin, vmax=vmax)
        last = int(data["agent"].last[0])
        y = data["agent"].features[0][: last + 1]
        ax.plot(y[:, 0], y[:, 1], color="white", lw=0.6, alpha=0.7, label="exploration trajectory (trial 1)")
        ax.set_title(labels[mi])
        ax.set_xlabel("angle phi from hanging [rad]")
    axes[0][0].set_ylabel("angular velocity [rad/s]")
    axes[0][0].legend(fontsize=7, loc="lower left")
    jfig.shared_colorbar(fig, im, axes, "mean normalised reward")
    fig.suptitle(f"Estimated reward on the pendulum's plane (mean over {theta.shape[1]} trials, each normalised by "
                 "its max |R_hat|)")
    save_figure(fig, path)


def figures(res, domain: Domain, s: Settings, out_dir: str, forward: ForwardRLResult) -> None:
    """fig5_learning, fig5_pairs and fig5_reward (``experiment.figure_format``) from the batch ``res`` and the
    forward-RL stage."""
    ext = s.experiment.figure_format
    methods = list(s.experiment.methods)
    labels = [METHOD_LABELS[m] for m in methods]
    theta = np.asarray(res.theta[0, :, 0])  # [M, R, K]
    pairs = forward.data["pairs"]
    figure_learning(os.path.join(out_dir, f"fig5_learning.{ext}"), forward.data["moving"], s, methods, labels)
    figure_pairs(os.path.join(out_dir, f"fig5_pairs.{ext}"), pairs, s)
    figure_reward(os.path.join(out_dir, f"fig5_reward.{ext}"), domain.params, theta, pairs, methods, labels)
