"""Structured configs (Hydra ConfigStore), validation at start-up, and the Static / Dynamic split.

The Hydra config is converted ONCE into frozen, hashable ``Settings`` (Static: shapes and loop lengths) and a
``Dynamic`` pytree of arrays (values that may be batched or changed without recompiling). No DictConfig ever
enters jit. Every rule a user can break raises ``ConfigError`` naming the key, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import importlib
import re
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

DOMAIN_MODULES = {
    "grid3d2d": "jaxal.domains.grid3d2d",
    "linkarms": "jaxal.domains.linkarms",
    "mc2pendulum": "jaxal.domains.mc2pendulum",
}
# The stages' choice lists, defined once in the core (jaxal.core.defaults, which imports no JAX).
from jaxal.core.defaults import BANDWIDTHS, EXPECTATIONS, FEATURE_KINDS, LSCDE_SCORES, METHODS  # noqa: E402

# Ranges of the user-set reals that become float32 arrays (see README "Bad input"): beyond them the kernels are
# already all 0 or all 1 (sigma), the ridge is below or above float32 resolution (lambda), or the value itself is
# not representable in float32.
SIGMA_RANGE = (1e-6, 1e6)
LAMBDA_RANGE = (1e-12, 1e12)
WIDTH_RANGE = (1e-6, 1e6)
SCALE_RANGE = (1e-6, 1e6)  # per-dimension multiples of sigma; the widths stay in SIGMA_RANGE (clipped)
FLOAT32_SAFE = 1e30  # the largest step size or margin accepted (float32 overflows at 3.4e38)
SEED_MAX = 2**32 - 1  # jax.random.key keeps 32 bits of the seed: 2**32 would be seed 0 again
NAME_PATTERN = r"[A-Za-z0-9][A-Za-z0-9_.-]*"  # experiment.name names output files (table3.csv, ...)


class ConfigError(ValueError):
    """A user-settable value breaks a rule: names the key, the value and what is allowed."""

    def __init__(self, key: str, value: Any, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"invalid config: {key}={value!r}: {allowed}")


def logspace(start: float, stop: float, num: int) -> list[float]:
    """OmegaConf resolver ``${logspace:start,stop,num}``: a log-spaced grid as a plain list."""
    return [float(v) for v in np.logspace(float(start), float(stop), int(num))]


if not OmegaConf.has_resolver("logspace"):
    OmegaConf.register_new_resolver("logspace", logspace)


@dataclass(frozen=True)
class SweepSettings:
    """Values swept inside ONE batch (padded and masked to one shape); None = no sweep."""

    n_paired: tuple[int, ...] | None = None


@dataclass(frozen=True)
class ExperimentSettings:
    name: str = "tables"
    n_reps: int = 20
    seed: int = 0
    x64: bool = False
    methods: tuple[str, ...] = METHODS
    sweep: SweepSettings = field(default_factory=SweepSettings)
    max_batch: int | None = None
    devices: str = "1"
    figures: bool = True


@dataclass(frozen=True)
class LSCDESettings:
    n_kernels: int = 100  # b = min(n_kernels, n_paired): more kernels than samples is capped, not an error
    n_folds: int = 5
    sigma_grid: tuple[float, ...] = tuple(logspace(-1.5, 1.5, 9))
    lambda_grid: tuple[float, ...] = tuple(logspace(-3, 1, 9))
    score: str = "nll"
    cv_mask_heldout_centres: bool = False
    standardize: bool = False
    bandwidth: str = "shared"  # Proposed / Proposed (density): eq. 5's one sigma, or per-dimension widths
    # Per-dimension multiples of the shared optimum's sigma (Proposed (per-dim), bandwidth=per_dim): half-decade
    # steps from a tenth (sharper) to a hundred (the top: "off", a factor above 0.99 over 14 shared widths).
    scale_grid: tuple[float, ...] = tuple(logspace(-1, 2, 7))
    per_dim_passes: int = 2


@dataclass(frozen=True)
class REIRLSettings:
    gamma: float = 0.98
    epsilon: float = 0.05
    n_samples: int = 1000
    n_iters: int = 1000
    step_size: float = 1.0
    max_backtracks: int = 12
    ladder_chunk: int = 4
    tol: float = 1e-5  # stop: proximal-gradient mapping norm <= tol |f_hat| (bounded dual)
    direction_tol: float = 1e-3  # stop: |theta/|theta|| moved <= this over a window (unbounded dual)
    window: int = 25  # iterations between direction checks
    accelerate: bool = True  # FISTA with adaptive restart; false = plain proximal gradient
    until_converged: bool = True  # false: exactly n_iters iterations (the fixed-count algorithm)


@dataclass(frozen=True)
class MappingSettings:
    expectation: str = "mean"


@dataclass(frozen=True)
class FeatureSettings:
    kind: str = "onehot"
    rbf_width: float = 1.0


@dataclass(frozen=True)
class VISettings:
    n_sweeps: int = 1000  # the cap
    tol: float = 1e-6  # stop: max|V_n - V_(n-1)| <= tol max|V_n|


@dataclass(frozen=True)
class Settings:
    """All Static settings of one run (hashable: usable as a jit static argument or a cache key)."""

    domain: Any
    experiment: ExperimentSettings = field(default_factory=ExperimentSettings)
    lscde: LSCDESettings = field(default_factory=LSCDESettings)
    reirl: REIRLSettings = field(default_factory=REIRLSettings)
    mapping: MappingSettings = field(default_factory=MappingSettings)
    features: FeatureSettings = field(default_factory=FeatureSettings)
    vi: VISettings = field(default_factory=VISettings)


SECTIONS = {
    "experiment": ExperimentSettings,
    "lscde": LSCDESettings,
    "reirl": REIRLSettings,
    "mapping": MappingSettings,
    "features": FeatureSettings,
    "vi": VISettings,
}


class Dynamic(NamedTuple):
    """Hyperparameters that are traced arrays: changing them does not recompile (docs/design.md 2)."""

    sigma_grid: Any  # [n_sigma]
    lambda_grid: Any  # [n_lambda]
    gamma: Any  # []
    epsilon: Any  # []
    step_size: Any  # []
    scale_grid: Any = None  # [n_scale] per-dimension scales of the per-dimension LSCDE search


def dynamic(settings: Settings, dtype=np.float32) -> Dynamic:
    """The Dynamic pytree of a run (NumPy arrays; the caller moves them to the device)."""
    return Dynamic(
        sigma_grid=np.asarray(settings.lscde.sigma_grid, dtype),
        lambda_grid=np.asarray(settings.lscde.lambda_grid, dtype),
        gamma=np.asarray(settings.reirl.gamma, dtype),
        epsilon=np.asarray(settings.reirl.epsilon, dtype),
        step_size=np.asarray(settings.reirl.step_size, dtype),
        scale_grid=np.asarray(settings.lscde.scale_grid, dtype),
    )


# ---------------------------------------------------------------------------------------------------------
# Conversion from Hydra's DictConfig


def _freeze(cls, data: Any, prefix: str):
    """Build frozen dataclass ``cls`` from plain ``data`` (lists -> tuples), type-checked by OmegaConf."""
    _check_keys(cls, data, prefix)
    try:
        schema = _writable(OmegaConf.structured(cls))
        node = OmegaConf.merge(schema, OmegaConf.create(data if data is not None else {}))
        plain = OmegaConf.to_container(node, resolve=True)
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None) or ""
        msg = str(err).splitlines()[0]
        hint = _field_hint(cls, key)
        allowed = describe(hint) if hint is not None else msg
        raise ConfigError(f"{prefix}.{key}".rstrip("."), getattr(err, "value", None), allowed) from None
    return _build(cls, plain)


def _check_keys(cls, data: Any, prefix: str) -> None:
    """Unknown keys (``+reirl.epsilonn=0.1``) and non-bool values of bool fields, named before OmegaConf sees them
    (OmegaConf turns any integer into a bool and reports an unknown key without its value)."""
    if data is None:
        return
    names = [f.name for f in dataclasses.fields(cls)]
    if not isinstance(data, dict):
        raise ConfigError(prefix, data, f"a mapping with keys {', '.join(names)}")
    hints = typing.get_type_hints(cls)
    for key, value in data.items():
        full = f"{prefix}.{key}"
        if key not in names:
            raise ConfigError(full, value, f"not a key of {prefix}; allowed: {', '.join(names)}")
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            _check_keys(hint, value, full)
        elif hint is bool and not isinstance(value, bool):
            raise ConfigError(full, value, "true or false")


def _field_hint(cls, key: str):
    """The type hint of dotted ``key`` (list indices dropped) inside dataclass ``cls``, or None."""
    hint = cls
    for part in key.split("[")[0].split("."):
        if not part:
            continue
        if not dataclasses.is_dataclass(hint):
            return None
        hints = typing.get_type_hints(hint)
        if part not in hints:
            return None
        hint = hints[part]
    return None if hint is cls else hint


def describe(hint) -> str:
    """What a field of type ``hint`` accepts, in words (the 'allowed' part of a ConfigError)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is bool:
        return "true or false"
    if hint is int:
        return "an integer"
    if hint is float:
        return "a number"
    if hint is str:
        return "a string"
    if origin in (tuple, list):
        item = describe(args[0]) if args and args[0] is not Any else "a value"
        return "a list of " + {"an integer": "integers", "a number": "numbers", "a string": "strings"}.get(
            item, "values"
        )
    if type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return "null or " + (describe(rest[0]) if len(rest) == 1 else "a value")
    if dataclasses.is_dataclass(hint):
        return "a mapping with keys " + ", ".join(f.name for f in dataclasses.fields(hint))
    return "a value of the documented type"


def _writable(node):
    """Frozen dataclasses make read-only nodes (nested ones too); merging user values needs them writable."""
    OmegaConf.set_readonly(node, None)
    if isinstance(node, DictConfig):
        for key in node:
            child = node._get_node(key)
            if isinstance(child, DictConfig):
                _writable(child)
    return node


def _build(cls, plain: dict):
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        value = plain.get(f.name)
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint) and isinstance(value, dict):
            value = _build(hint, value)
        elif isinstance(value, list):
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        kwargs[f.name] = value
    return cls(**kwargs)


def domain_module(name: str):
    """The module of a domain (lazy import), or a ConfigError listing the known domains."""
    if name not in DOMAIN_MODULES:
        raise ConfigError("domain", name, f"allowed: {', '.join(DOMAIN_MODULES)}")
    return importlib.import_module(DOMAIN_MODULES[name])


def _check(cond: bool, key: str, value: Any, allowed: str) -> None:
    if not cond:
        raise ConfigError(key, value, allowed)


def _real_in(v: Any, lo: float, hi: float) -> bool:
    """A finite real number (not a bool) in [lo, hi]."""
    return isinstance(v, int | float) and not isinstance(v, bool) and bool(np.isfinite(v)) and lo <= v <= hi


def validate_common(s: Settings, n_paired_max: int, n_demos: int, horizon: int) -> None:
    """Rules shared by every domain (the domain adds its own, e.g. goals on the grid)."""
    validate_sections(s)
    e, lc = s.experiment, s.lscde
    _check(n_paired_max >= 2, "domain.n_paired", n_paired_max, "an integer >= 2")
    _check(n_demos >= 1, "domain.n_demos", n_demos, "an integer >= 1")
    _check(horizon >= 1, "domain.horizon", horizon, "an integer >= 1 (horizon > 0)")
    n_min = min(e.sweep.n_paired) if e.sweep.n_paired else n_paired_max
    _check(
        lc.n_folds <= n_min, "lscde.n_folds", lc.n_folds, f"at most the number of paired samples ({n_min})"
    )


def validate_sections(s: Settings) -> None:
    """The rules that need nothing of the domain (``load`` checks them before importing the domain and JAX)."""
    e, lc, r = s.experiment, s.lscde, s.reirl
    _check(
        re.fullmatch(NAME_PATTERN, e.name) is not None,
        "experiment.name",
        e.name,
        "a file-name stem: letters, digits, '_', '.', '-', not starting with '.' (it names output files)",
    )
    _check(e.n_reps >= 1, "experiment.n_reps", e.n_reps, "an integer >= 1")
    _check(0 <= e.seed <= SEED_MAX, "experiment.seed", e.seed, f"an integer in [0, {SEED_MAX}] (32-bit seed)")
    for m in e.methods:
        _check(m in METHODS, "experiment.methods", m, f"each one of {list(METHODS)}")
    _check(len(e.methods) >= 1, "experiment.methods", list(e.methods), "a non-empty list")
    _check(len(set(e.methods)) == len(e.methods), "experiment.methods", list(e.methods), "no repeats")
    _check(e.max_batch is None or e.max_batch >= 1, "experiment.max_batch", e.max_batch, "null or >= 1")
    _check(
        e.devices == "auto" or (e.devices.isdigit() and int(e.devices) >= 1),
        "experiment.devices",
        e.devices,
        "'auto' or an integer >= 1",
    )
    if e.sweep.n_paired is not None:
        _check(
            len(e.sweep.n_paired) >= 1,
            "experiment.sweep.n_paired",
            list(e.sweep.n_paired),
            "a non-empty list of integers >= 2",
        )
        for n in e.sweep.n_paired:
            _check(n >= 2, "experiment.sweep.n_paired", n, "integers >= 2")
        _check(
            len(set(e.sweep.n_paired)) == len(e.sweep.n_paired),
            "experiment.sweep.n_paired",
            list(e.sweep.n_paired),
            "no repeats (each value is a table column)",
        )
    _check(lc.n_kernels >= 1, "lscde.n_kernels", lc.n_kernels, "an integer >= 1")
    _check(lc.n_folds >= 2, "lscde.n_folds", lc.n_folds, "an integer >= 2")
    _check(len(lc.sigma_grid) >= 1, "lscde.sigma_grid", list(lc.sigma_grid), "a non-empty list of values > 0")
    for v in lc.sigma_grid:
        _check(
            _real_in(v, *SIGMA_RANGE),
            "lscde.sigma_grid",
            v,
            f"Gaussian widths in [{SIGMA_RANGE[0]:g}, {SIGMA_RANGE[1]:g}] (in the units the fit works in)",
        )
    _check(
        len(lc.lambda_grid) >= 1, "lscde.lambda_grid", list(lc.lambda_grid), "a non-empty list of values > 0"
    )
    for v in lc.lambda_grid:
        _check(
            _real_in(v, *LAMBDA_RANGE),
            "lscde.lambda_grid",
            v,
            f"ridge regularisers in [{LAMBDA_RANGE[0]:g}, {LAMBDA_RANGE[1]:g}]",
        )
    _check(lc.score in LSCDE_SCORES, "lscde.score", lc.score, f"one of {list(LSCDE_SCORES)}")
    _check(lc.bandwidth in BANDWIDTHS, "lscde.bandwidth", lc.bandwidth, f"one of {list(BANDWIDTHS)}")
    validate_scale_grid(lc.scale_grid, "lscde.scale_grid")
    _check(lc.per_dim_passes >= 1, "lscde.per_dim_passes", lc.per_dim_passes, "an integer >= 1")
    _check(0.0 <= r.gamma < 1.0, "reirl.gamma", r.gamma, "a discount rate in [0, 1)")
    _check(_real_in(r.epsilon, 0.0, FLOAT32_SAFE), "reirl.epsilon", r.epsilon, f"a margin in [0, {FLOAT32_SAFE:g}]")
    _check(r.n_samples >= 1, "reirl.n_samples", r.n_samples, "an integer >= 1")
    _check(r.n_iters >= 1, "reirl.n_iters", r.n_iters, "an integer >= 1 (the cap)")
    _check(
        _real_in(r.step_size, 0.0, FLOAT32_SAFE) and r.step_size > 0,
        "reirl.step_size",
        r.step_size,
        f"a step in (0, {FLOAT32_SAFE:g}]",
    )
    _check(0 <= r.max_backtracks <= 60, "reirl.max_backtracks", r.max_backtracks, "an integer in [0, 60]")
    _check(1 <= r.ladder_chunk <= 61, "reirl.ladder_chunk", r.ladder_chunk, "an integer in [1, 61]")
    for key, v in (("reirl.tol", r.tol), ("reirl.direction_tol", r.direction_tol), ("vi.tol", s.vi.tol)):
        _check(_real_in(v, 0.0, 1.0) and v > 0, key, v, "a tolerance in (0, 1]")
    _check(r.window >= 1, "reirl.window", r.window, "an integer >= 1")
    _check(
        s.mapping.expectation in EXPECTATIONS,
        "mapping.expectation",
        s.mapping.expectation,
        f"one of {list(EXPECTATIONS)}",
    )
    _check(
        s.features.kind in FEATURE_KINDS, "features.kind", s.features.kind, f"one of {list(FEATURE_KINDS)}"
    )
    _check(
        _real_in(s.features.rbf_width, *WIDTH_RANGE),
        "features.rbf_width",
        s.features.rbf_width,
        f"a width in [{WIDTH_RANGE[0]:g}, {WIDTH_RANGE[1]:g}]",
    )
    _check(s.vi.n_sweeps >= 1, "vi.n_sweeps", s.vi.n_sweeps, "an integer >= 1 (the cap)")


def validate_scale_grid(scale_grid: Sequence, key: str) -> None:
    """Per-dimension scales: a non-empty list of reals in ``SCALE_RANGE`` (the widths they give are clipped to
    ``SIGMA_RANGE`` by the search)."""
    lo, hi = SCALE_RANGE
    allowed = f"a non-empty list of scales in [{lo:g}, {hi:g}] (multiples of the shared sigma)"
    _check(len(scale_grid) >= 1, key, list(scale_grid), allowed)
    for v in scale_grid:
        _check(_real_in(v, lo, hi), key, v, allowed)


def key_error(key: str, domains: Sequence[str]) -> str | None:
    """None when dotted ``key`` names a config key, section or nested mapping (of at least one of ``domains``);
    otherwise what is allowed where it goes wrong (the CLI checks overrides with it before Hydra does)."""
    parts = key.split(".")
    if parts[0] != "domain" and parts[0] not in SECTIONS:
        return f"not a config key; allowed: domain, {', '.join(SECTIONS)}"
    classes = [domain_module(d).Config for d in domains] if parts[0] == "domain" else [SECTIONS[parts[0]]]
    errors = []
    for cls in classes:
        hint, where = cls, parts[0]
        for part in parts[1:]:
            names = [f.name for f in dataclasses.fields(hint)] if dataclasses.is_dataclass(hint) else []
            if part not in names:
                errors.append(f"not a key of {where}; allowed: {', '.join(names)}" if names else f"{where} has no keys")
                break
            hint, where = typing.get_type_hints(hint)[part], f"{where}.{part}"
        else:
            return None
    return errors[0]


def load(cfg: DictConfig | dict) -> Settings:
    """Validate a composed config and convert it into frozen ``Settings`` (raises ``ConfigError``)."""
    data = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    dom = data.get("domain") or {}
    name = dom.get("name") if isinstance(dom, dict) else dom
    if str(name) not in DOMAIN_MODULES:
        raise ConfigError("domain", name, f"allowed: {', '.join(DOMAIN_MODULES)}")
    sections = SECTIONS
    unknown = set(data) - set(sections) - {"domain", "hydra"}
    if unknown:
        key = sorted(unknown)[0]
        raise ConfigError(key, data[key], f"not a config section; allowed: domain, {', '.join(sections)}")
    kwargs = {k: _freeze(cls, data.get(k), k) for k, cls in sections.items()}
    exp = kwargs["experiment"]
    if isinstance(exp.devices, int):
        kwargs["experiment"] = dataclasses.replace(exp, devices=str(exp.devices))
    validate_sections(Settings(domain=None, **kwargs))  # fails fast: the domain module imports JAX
    module = domain_module(str(name))
    settings = Settings(domain=_freeze(module.Config, dom, "domain"), **kwargs)
    module.validate(settings)
    return settings
