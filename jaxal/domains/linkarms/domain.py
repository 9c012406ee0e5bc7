"""The link arms as a ``Domain`` (paper sec. IV-B; docs/design.md 4.2): ``build``, the evaluation of a learned
reward (the greedy rollout from ``agent_init``, Table IV's end points, condition b's tip direction), and ``tables``.
"""

from __future__ import annotations

import string

import jax.numpy as jnp
import numpy as np

from jaxal.config import Settings
from jaxal.core import mdp
from jaxal.domains import tabular
from jaxal.domains.base import Domain, PaperRef, TableSpec
from jaxal.domains.linkarms.config import degrees_text
from jaxal.domains.linkarms.geometry import BIN_WIDTH, end_effector_direction, wrap_angle
from jaxal.domains.linkarms.pairs import paired_samples, unpaired_samples
from jaxal.domains.linkarms.params import ArmsParams, build_params, feature_map

HALF_BIN = BIN_WIDTH / 2.0  # 11.25 degrees: "points where the expert does" (docs/design.md 4.2)
# A float32 direction error exactly at half a bin still counts as within it.
DIRECTION_TOL = 1e-5
END_METRICS = ("end1_x", "end1_y", "end2_x", "end2_y", "end3_x", "end3_y")
END_LABELS = {f"end{i}_{a}": f"{o} {a}" for i, o in ((1, "1st"), (2, "2nd"), (3, "3rd")) for a in "xy"}


def condition_labels(n: int) -> tuple[str, ...]:
    """Conditions are named a), b), ... as in sec. IV-B 2."""
    return tuple(string.ascii_lowercase[i] for i in range(n))


def build(s: Settings) -> Domain:
    """The link arms as a ``Domain`` (sec. IV-B; docs/design.md 4.2): ``tabular.tabular_domain`` with the arms'
    paired samples and metrics (the greedy rollout from ``agent_init``).

    The expert's goal is absorbing (only "stay" and moves blocked back onto the goal are optimal there), so the
    demonstrations pad themselves. "optimal" where a condition has no agent ground truth (b) is the uniform random
    policy: harmless, and the report leaves Optimal out of such conditions (condition_has_truth).
    """
    d = s.domain
    params = build_params(s)
    fmap = feature_map(params.agent.state_features, s.features.rbf_width)
    eval_steps = d.eval_steps

    def arms_metrics(p: ArmsParams, c, ev: tabular.Evaluation):
        successor = mdp.policy_successor(p.agent.table, ev.policy)
        final = mdp.rollout(successor, p.agent_init, eval_steps)
        ends = p.agent.state_features[final]
        error = jnp.abs(wrap_angle(end_effector_direction(ends) - p.expert_direction[c]))
        goal = p.agent_goal[c]
        out = {name: ends[i] for i, name in enumerate(END_METRICS)}
        out.update(
            direction_match=(error <= HALF_BIN + DIRECTION_TOL).astype(ev.reward.dtype),
            direction_error_deg=jnp.rad2deg(error),
            goal_reached=jnp.where(goal >= 0, (final == goal).astype(ev.reward.dtype), jnp.nan),
            terminal_fixed=successor[final] == final,
            terminal_at_argmax=ev.ties[final],
        )
        return out

    return tabular.tabular_domain(
        s, name="linkarms", params=params, condition_labels=condition_labels(len(d.expert_goals)),
        condition_has_truth=tuple(g is not None for g in d.agent_goals), feature_map=fmap,
        paired_samples=paired_samples, metrics_of=arms_metrics, implicit=d.visit_counts)._replace(
            unpaired_samples=unpaired_samples)


def _conditions_text(s: Settings) -> str:
    d = s.domain
    goals = "; ".join(f"{c}) {degrees_text(g)}" for c, g in zip(condition_labels(len(d.expert_goals)),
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
    init = degrees_text(s.domain.agent_init)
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
