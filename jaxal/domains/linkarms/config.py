"""``domain.*`` keys of the link arms (configs/domain/linkarms.yaml): ``Config`` and ``validate`` (paper sec. IV-B 2).

Goals and the initial posture are given in degrees, as absolute link orientations on the 16-bin lattice
(multiples of 22.5), and must be allowed postures.
"""

from __future__ import annotations

import string
from dataclasses import dataclass
from typing import Any

import numpy as np

from jaxal import rules
from jaxal.config import ConfigError, Settings, validate_common
from jaxal.domains.linkarms.geometry import AGENT_LINKS, EXPERT_LINKS, N_BINS, angle_to_bin, state_index
from jaxal.domains.linkarms.pairs import N_PAIRS
from jaxal.domains.linkarms.transitions import ArmTables, build_tables

# The paper's goal conditions (sec. IV-B 2): expert reward 1 at these absolute link angles; b) has no agent
# ground truth.
CONDITION_LABELS = ("(pi/2, pi/2)", "(pi/4, pi/2)")
CONDITION_HAS_TRUTH = (True, False)
LATTICE_DEG = 360.0 / N_BINS  # 22.5 degrees between neighbouring angles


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


def degrees_text(angles) -> str:
    """A posture in degrees as the tables and figures print it, e.g. ``(90, 90)``."""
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
