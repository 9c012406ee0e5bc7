"""``domain.*`` settings of mountain car -> pendulum: the decided defaults, the choice lists, ``Config`` and
``validate`` (configs/domain/mc2pendulum.yaml; docs/design.md 4.3)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from jaxal import rules
from jaxal.config import ConfigError, Settings, validate_common

# Decided settings of docs/design.md 4.3: the defaults of ``Config`` and of the kernels' keyword arguments.
N_DEMOS = 30
DEMO_HORIZON = 200
N_PAIRS = 100  # K corresponding points
N_REIRL = 1000
REIRL_HORIZON = 200
MAX_STEPS = 500  # pendulum episode limit, also the exploration trajectory's limit
N_CANDIDATES = 128  # exploration rollouts tried at once; the first that reaches upright is used
LATTICE = 11
PHI_RANGE = (-np.pi, np.pi)
PHI_DOT_RANGE = (-8.0, 8.0)

# What the string-valued keys allow.
REWARD_NORMS = ("maxabs", "shifted")
PAIRS_MODES = ("per_trial", "shared")
REIRL_STARTS = ("hanging", "uniform")
EXPLORE_SELECT = ("first", "shortest")
EXPLORE_POLICIES = ("pump", "gaussian")
# Engine methods this domain runs (there is no agent ground truth, so no Optimal baseline), with their labels: the
# engine's own names, as in every other domain's tables, per_repetition.csv and artifacts (Proposed is the LSCDE
# mapping of the paper's Fig. 5).
METHOD_LABELS = {
    "Proposed": "Proposed",
    "Proposed (density)": "Proposed (density)",
    "Proposed (per-dim)": "Proposed (per-dim)",
    "Proposed (OT)": "Proposed (OT)",
    "LinearRegression": "LinearRegression",
    "Random": "Random",
}


def _finite(v) -> bool:
    # finite in float32 too: the values become float32 arrays
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and abs(v) <= 1e30


def _real(check, allowed: str) -> rules.Rule:
    """A finite real number (not a bool) for which ``check`` holds."""
    return rules.Rule(lambda v: _finite(v) and check(v), allowed)


_POSITIVE_INT = rules.at_least(1)
_RATE = _real(lambda v: v >= 0, "a finite value >= 0")


@dataclass(frozen=True)
class DPGConfig:
    """``domain.dpg.*``: COPDAC-Q on each estimated reward (docs/design.md 3.6)."""

    n_episodes: int = rules.field(1000, _POSITIVE_INT)
    max_steps: int = rules.field(500, _POSITIVE_INT)  # episode limit; also the greedy evaluation's limit
    sigma_b: float = rules.field(1.0, _RATE)  # behaviour noise sd (fixed)
    a_theta: float = rules.field(0.1, _RATE)
    a_w: float = rules.field(0.03, _RATE)
    a_v: float = rules.field(0.03, _RATE)
    gamma: float = rules.field(0.98, _real(lambda v: 0 <= v < 1, "a discount rate in [0, 1)"))
    chunk: int = rules.field(50, _POSITIVE_INT)  # episodes per jitted call (progress is printed after each)
    # moving-average window of the learning curves (paper: 50); at most n_episodes: validate
    window: int = rules.field(50, _POSITIVE_INT)
    # first_below_episode: first episode whose moving average is below this
    threshold: float = rules.field(200.0, _real(lambda v: v > 0, "a step count > 0"))
    project_actor: bool = True  # docs/design.md 3.6's projected actor step; false = the literal update
    # maxabs: R / max|R| over the lattice | shifted: (R - max) / (max - min)
    reward_norm: str = rules.field("maxabs", rules.one_of(REWARD_NORMS))
    # starts_success_share: the final greedy policy from this many angles at rest
    eval_starts: int = rules.field(16, _POSITIVE_INT)


@dataclass(frozen=True)
class Config:
    """``domain.*`` keys of mountain car -> pendulum (configs/domain/mc2pendulum.yaml)."""

    name: str = "mc2pendulum"
    n_paired: int = N_PAIRS  # K corresponding points
    n_demos: int = N_DEMOS  # expert demonstrations
    horizon: int = DEMO_HORIZON  # demonstration and REIRL-sample horizon H (>= 2: validate)
    # per_trial: each trial draws its own two trajectories | shared: drawn once
    pairs: str = rules.field("per_trial", rules.one_of(PAIRS_MODES))
    # pump: u_max sign(phi_dot) + noise | gaussian: i.i.d. (or AR(1)) torques
    explore_policy: str = rules.field("pump", rules.one_of(EXPLORE_POLICIES))
    # sd of the pumping policy's torque noise
    explore_pump_sd: float = rules.field(1.0, _real(lambda v: v >= 0, "a sd >= 0"))
    explore_sigma: float = rules.field(2.0, _real(lambda v: v > 0, "a sd > 0"))  # sd of the Gaussian torque
    # AR(1) correlation of the exploration noise (0 = i.i.d.)
    explore_corr: float = rules.field(0.0, _real(lambda v: 0 <= v < 1, "a correlation in [0, 1)"))
    explore_candidates: int = rules.field(N_CANDIDATES, _POSITIVE_INT)
    explore_max_steps: int = rules.field(MAX_STEPS, _POSITIVE_INT)
    # first | shortest candidate that reaches upright
    explore_select: str = rules.field("first", rules.one_of(EXPLORE_SELECT))
    # REIRL samples' start: hanging (the task's d_0) | uniform (literal variant)
    reirl_start: str = rules.field("hanging", rules.one_of(REIRL_STARTS))
    # rad; the episode ends within this of upright
    upright_tol: float = rules.field(0.25, _real(lambda v: 0 < v < np.pi, "an angle in (0, pi) rad"))
    lattice: int = rules.field(LATTICE, rules.at_least(2))  # n x n RBF lattice of the reward and DPG features
    dpg: DPGConfig = field(default_factory=DPGConfig)


def _check(cond: bool, key: str, value: Any, allowed: str) -> None:
    if not cond:
        raise ConfigError(key, value, allowed)


def validate(s: Settings) -> None:
    """This domain's cross-field rules on top of ``validate_common`` (which checks the per-field rules declared
    beside ``Config``'s fields); ConfigError names the key, value and what is allowed."""
    d, g = s.domain, s.domain.dpg
    validate_common(s, d.n_paired, d.n_demos, d.horizon)
    allowed = list(METHOD_LABELS)
    for m in s.experiment.methods:
        _check(m in METHOD_LABELS, "experiment.methods", m,
               f"each one of {allowed} (the pendulum has no ground-truth reward, so no Optimal baseline)")
    _check("mce" not in s.irl.solvers, "irl.solvers", list(s.irl.solvers),
           "reirl only (MCE IRL needs a tabular model; the pendulum's states are continuous)")
    _check(s.experiment.sweep.n_paired is None, "experiment.sweep.n_paired", s.experiment.sweep.n_paired,
           "null (mc2pendulum has no sweep; set domain.n_paired)")
    _check(s.experiment.sweep.n_unpaired is None, "experiment.sweep.n_unpaired", s.experiment.sweep.n_unpaired,
           "null (mc2pendulum has no sweep; set alignment.n_unpaired)")
    _check(s.features.kind == "rbf", "features.kind", s.features.kind,
           "rbf (the pendulum's reward features are the RBF lattice of domain.lattice)")
    # Not a field rule: validate_common's horizon >= 1 comes first, with its own message.
    _check(d.horizon >= 2, "domain.horizon", d.horizon, "an integer >= 2")
    _check(g.window <= g.n_episodes, "domain.dpg.window", g.window,
           f"at most domain.dpg.n_episodes ({g.n_episodes}): the moving average needs one full window")
