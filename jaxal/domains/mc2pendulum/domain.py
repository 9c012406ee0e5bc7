"""Mountain car -> pendulum as a ``Domain`` (paper sec. IV-C; docs/design.md 4.3) and its table.

There is one condition (the swing-up) and no ground-truth reward, so no Optimal baseline. ``evaluate`` returns
cheap diagnostics of R_hat on the lattice; the forward RL (COPDAC-Q) runs after the batch (``copdac.forward_rl``).
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxal.config import Settings
from jaxal.core import metrics
from jaxal.core.features import FeatureMap
from jaxal.domains.base import Domain, PaperRef, TableSpec
from jaxal.domains.mc2pendulum.config import METHOD_LABELS
from jaxal.domains.mc2pendulum.dynamics import PendulumParams
from jaxal.domains.mc2pendulum.lattices import (
    MC2PendulumParams,
    agent_psi,
    build_params,
    lattice_rewards,
    trajectory_features,
)
from jaxal.domains.mc2pendulum.pairs import paired_samples, pairs_key, unpaired_samples
from jaxal.domains.mc2pendulum.trajectories import expert_demos, reirl_samples

CONDITION_LABELS = ("swing-up",)
CONDITION_HAS_TRUTH = (False,)
# The forward-RL stage's metrics in the table (copdac.dpg_metrics).
TABLE_METRICS = ("mean_steps", "first_below_episode", "success_share", "final_ma_below", "starts_success_share")


def params_from_settings(s: Settings) -> MC2PendulumParams:
    d = s.domain
    return build_params(
        pendulum=PendulumParams(upright_tol=float(d.upright_tol)),
        lattice_size=d.lattice,
        explore_sigma=d.explore_sigma,
        explore_corr=d.explore_corr,
        pump_sd=d.explore_pump_sd,
    )


def build(s: Settings) -> Domain:
    """Mountain car -> pendulum as a ``Domain`` (docs/design.md 4.3); DPG runs after the batch (``forward_rl``)."""
    d = s.domain
    params = params_from_settings(s)
    fmap = FeatureMap(params.reward_centres, params.reward_widths)
    n_samples = s.reirl.n_samples
    explore = (d.explore_candidates, d.explore_max_steps, d.explore_select, d.explore_policy)

    def paired(p, key, n_max):
        if d.pairs == "shared":
            key = pairs_key(s, key)
        return paired_samples(p, key, n_max, *explore)

    def unpaired(p, k_x, k_y, m):
        return unpaired_samples(p, k_x, k_y, m, *explore)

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
            **metrics.reward_flags(ties, lattice_rewards(p, theta_half)),
            "R_hat": r,  # on the reward lattice: a learned output (artifacts.npz), not a metric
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
        unpaired_samples=unpaired,
    )


def tables(s: Settings) -> list:
    """The Fig. 5 summary table; its rows carry the methods' labels (``LSCDE`` for ``Proposed``)."""
    g = s.domain.dpg
    return [TableSpec("table_mc2pendulum", "Mountain car -> pendulum (Fig. 5 summary)", TABLE_METRICS,
                      {"mean_steps": "mean steps", "first_below_episode": f"first MA < {g.threshold:g}",
                       "success_share": "greedy success (hanging)",
                       "final_ma_below": f"final MA{g.window} < {g.threshold:g}",
                       "starts_success_share": f"greedy success ({g.eval_starts} starts)"}, 2,
                      METHOD_LABELS, paper=PaperRef("Fig. 5", {label: label for label in CONDITION_LABELS}),
                      note=NOTE)]


# What the paper states of Fig. 5 in numbers: one sentence (its only paper value, jaxal/paper_values.csv).
NOTE = ("Fig. 5 has no printed values; the paper's text says that the proposed method learned a successful "
        "deterministic policy in all (5) trials, read here as the greedy policy's swing-up from hanging "
        "(greedy success); that linear regression 'improved the policy slowly' gives no number to compare.")
