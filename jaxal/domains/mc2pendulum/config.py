"""``domain.*`` settings of mountain car -> pendulum: the decided defaults, the choice lists, ``Config`` and
``validate`` (configs/domain/mc2pendulum.yaml; docs/design.md 4.3)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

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
# Engine methods this domain runs (there is no agent ground truth, so no Optimal baseline), with their labels.
METHOD_LABELS = {
    "Proposed": "LSCDE",
    "Proposed (density)": "LSCDE (density)",
    "Proposed (per-dim)": "LSCDE (per-dim)",
    "LinearRegression": "LinearRegression",
    "Random": "Random",
}


@dataclass(frozen=True)
class DPGConfig:
    """``domain.dpg.*``: COPDAC-Q on each estimated reward (docs/design.md 3.6)."""

    n_episodes: int = 1000
    max_steps: int = 500  # episode limit; also the greedy evaluation's limit
    sigma_b: float = 1.0  # behaviour noise sd (fixed)
    a_theta: float = 0.1
    a_w: float = 0.03
    a_v: float = 0.03
    gamma: float = 0.98
    chunk: int = 50  # episodes per jitted call (progress is printed after each)
    window: int = 50  # moving-average window of the learning curves (paper: 50)
    threshold: float = 200.0  # first_below_episode: first episode whose moving average is below this
    project_actor: bool = True  # docs/design.md 3.6's projected actor step; false = the literal update
    reward_norm: str = "maxabs"  # maxabs: R / max|R| over the lattice | shifted: (R - max) / (max - min)
    eval_starts: int = 16  # starts_success_share: the final greedy policy from this many angles at rest


@dataclass(frozen=True)
class Config:
    """``domain.*`` keys of mountain car -> pendulum (configs/domain/mc2pendulum.yaml)."""

    name: str = "mc2pendulum"
    n_paired: int = N_PAIRS  # K corresponding points
    n_demos: int = N_DEMOS  # expert demonstrations
    horizon: int = DEMO_HORIZON  # demonstration and REIRL-sample horizon H
    pairs: str = "per_trial"  # per_trial: each trial draws its own two trajectories | shared: drawn once
    explore_policy: str = "pump"  # pump: u_max sign(phi_dot) + noise | gaussian: i.i.d. (or AR(1)) torques
    explore_pump_sd: float = 1.0  # sd of the pumping policy's torque noise
    explore_sigma: float = 2.0  # sd of the Gaussian exploration torque
    explore_corr: float = 0.0  # AR(1) correlation of the exploration noise (0 = i.i.d.)
    explore_candidates: int = N_CANDIDATES
    explore_max_steps: int = MAX_STEPS
    explore_select: str = "first"  # first | shortest candidate that reaches upright
    reirl_start: str = "hanging"  # REIRL samples' start: hanging (the task's d_0) | uniform (literal variant)
    upright_tol: float = 0.25  # rad; the episode ends within this of upright
    lattice: int = LATTICE  # n x n RBF lattice of the reward and DPG features
    dpg: DPGConfig = field(default_factory=DPGConfig)


def _check(cond: bool, key: str, value: Any, allowed: str) -> None:
    if not cond:
        raise ConfigError(key, value, allowed)


def _finite(v) -> bool:
    # finite in float32 too: the values become float32 arrays
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and abs(v) <= 1e30


def validate(s: Settings) -> None:
    """Rules of this domain on top of ``validate_common`` (ConfigError names the key, value and what is allowed)."""
    d, g = s.domain, s.domain.dpg
    validate_common(s, d.n_paired, d.n_demos, d.horizon)
    allowed = list(METHOD_LABELS)
    for m in s.experiment.methods:
        _check(m in METHOD_LABELS, "experiment.methods", m,
               f"each one of {allowed} (the pendulum has no ground-truth reward, so no Optimal baseline)")
    _check(s.experiment.sweep.n_paired is None, "experiment.sweep.n_paired", s.experiment.sweep.n_paired,
           "null (mc2pendulum has no sweep; set domain.n_paired)")
    _check(s.features.kind == "rbf", "features.kind", s.features.kind,
           "rbf (the pendulum's reward features are the RBF lattice of domain.lattice)")
    _check(d.horizon >= 2, "domain.horizon", d.horizon, "an integer >= 2")
    _check(d.pairs in PAIRS_MODES, "domain.pairs", d.pairs, f"one of {list(PAIRS_MODES)}")
    _check(d.explore_policy in EXPLORE_POLICIES, "domain.explore_policy", d.explore_policy,
           f"one of {list(EXPLORE_POLICIES)}")
    _check(_finite(d.explore_pump_sd) and d.explore_pump_sd >= 0, "domain.explore_pump_sd", d.explore_pump_sd,
           "a sd >= 0")
    _check(_finite(d.explore_sigma) and d.explore_sigma > 0, "domain.explore_sigma", d.explore_sigma, "a sd > 0")
    _check(_finite(d.explore_corr) and 0 <= d.explore_corr < 1, "domain.explore_corr", d.explore_corr,
           "a correlation in [0, 1)")
    _check(d.explore_candidates >= 1, "domain.explore_candidates", d.explore_candidates, "an integer >= 1")
    _check(d.explore_max_steps >= 1, "domain.explore_max_steps", d.explore_max_steps, "an integer >= 1")
    _check(d.explore_select in EXPLORE_SELECT, "domain.explore_select", d.explore_select,
           f"one of {list(EXPLORE_SELECT)}")
    _check(d.reirl_start in REIRL_STARTS, "domain.reirl_start", d.reirl_start, f"one of {list(REIRL_STARTS)}")
    _check(_finite(d.upright_tol) and 0 < d.upright_tol < np.pi, "domain.upright_tol", d.upright_tol,
           "an angle in (0, pi) rad")
    _check(d.lattice >= 2, "domain.lattice", d.lattice, "an integer >= 2")
    for key, v in (("n_episodes", g.n_episodes), ("max_steps", g.max_steps), ("chunk", g.chunk),
                   ("window", g.window)):
        _check(v >= 1, f"domain.dpg.{key}", v, "an integer >= 1")
    _check(g.eval_starts >= 1, "domain.dpg.eval_starts", g.eval_starts, "an integer >= 1")
    for key, v in (("sigma_b", g.sigma_b), ("a_theta", g.a_theta), ("a_w", g.a_w), ("a_v", g.a_v)):
        _check(_finite(v) and v >= 0, f"domain.dpg.{key}", v, "a finite value >= 0")
    _check(g.window <= g.n_episodes, "domain.dpg.window", g.window,
           f"at most domain.dpg.n_episodes ({g.n_episodes}): the moving average needs one full window")
    _check(_finite(g.gamma) and 0 <= g.gamma < 1, "domain.dpg.gamma", g.gamma, "a discount rate in [0, 1)")
    _check(_finite(g.threshold) and g.threshold > 0, "domain.dpg.threshold", g.threshold, "a step count > 0")
    _check(g.reward_norm in REWARD_NORMS, "domain.dpg.reward_norm", g.reward_norm,
           f"one of {list(REWARD_NORMS)}")
