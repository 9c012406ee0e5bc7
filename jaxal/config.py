"""Structured configs (Hydra ConfigStore), validation at start-up, and the run's traced values.

The Hydra config is converted ONCE into frozen, hashable ``Settings``, whose stage sections are the stages' own
configs (``jaxal.core.lscde_config.LSCDEConfig``, ``reirl_config.REIRLConfig``, ``irl_config.IRLConfig``,
``vi_config.VIConfig``: each field with its default, its rule and whether it is static or traced). ``hypers``
gives the run's traced values, a pytree of arrays (values that may be batched or changed without recompiling),
by ``jaxal.rules.split`` of each stage's config. No DictConfig ever enters jit. Every rule a user can break raises
``ConfigError`` naming the key, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import functools
import re
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from jaxal import rules
from jaxal.core import defaults
from jaxal.core.alignment_config import AlignmentConfig, CouplingHyper
from jaxal.core.defaults import (  # noqa: F401
    BANDWIDTHS,
    EXPECTATIONS,
    FEATURE_KINDS,
    LSCDE_SCORES,
    MCE_OPTIMIZERS,
    MCE_PENALTIES,
    METHODS,
    SOLVERS,
)
from jaxal.core.irl_config import IRLConfig, MCEHyper
from jaxal.core.lscde_config import LSCDEConfig, LSCDEHyper
from jaxal.core.reirl_config import REIRLConfig, REIRLHyper
from jaxal.core.vi_config import VIConfig
from jaxal.errors import ConfigError  # noqa: F401  (re-exported: jaxal.config.ConfigError)
from jaxal.rules import describe

REPETITION_LAYOUTS = ("loop", "vmap")  # experiment.repetitions: how a chunk's repetitions run
FIGURE_FORMATS = ("png", "pdf", "svg")  # experiment.figure_format: what matplotlib writes without extras
# Ranges of the user-set reals that become float32 arrays (docs/reference.md, "Bad input"; the stages' own in
# jaxal.core.defaults).
SIGMA_RANGE = defaults.SIGMA_RANGE
LAMBDA_RANGE = defaults.LAMBDA_RANGE
WIDTH_RANGE = (1e-6, 1e6)
SCALE_RANGE = defaults.SCALE_RANGE
FLOAT32_SAFE = defaults.FLOAT32_SAFE
SEED_MAX = 2**32 - 1  # jax.random.key keeps 32 bits of the seed: 2**32 would be seed 0 again
NAME_PATTERN = r"[A-Za-z0-9][A-Za-z0-9_.-]*"  # experiment.name names output files (table3.csv, ...)


def logspace(start: float, stop: float, num: int) -> list[float]:
    """OmegaConf resolver ``${logspace:start,stop,num}``: a log-spaced grid as a plain list."""
    return [float(v) for v in np.logspace(float(start), float(stop), int(num))]


def _logspace_node(start: float, stop: float, num: int, _parent_) -> ListConfig:
    """``logspace`` as a ListConfig: OmegaConf 2.3's in-place ``OmegaConf.resolve`` (``--cfg job --resolve``) stores
    a resolver's Container result as a child node, but rejects a plain list (omegaconf PR #1093, fixed in 2.4)."""
    return ListConfig(logspace(start, stop, num), parent=_parent_)


if not OmegaConf.has_resolver("logspace"):
    OmegaConf.register_new_resolver("logspace", _logspace_node)


# Each section's per-field rules sit beside their fields (``jaxal.rules``); ``validate_sections`` checks them and
# holds the sections' cross-field rules in one place.
_NAME = "a file-name stem: letters, digits, '_', '.', '-', not starting with '.' (it names output files)"


@dataclass(frozen=True)
class SweepSettings:
    """Values swept inside ONE batch (padded and masked to one shape); None = no sweep."""

    n_paired: tuple[int, ...] | None = rules.field(
        None,
        rules.non_empty("a non-empty list of integers >= 2", skip_none=True),
        # 0 and 1 only where a method couples unpaired samples (``validate_sections``)
        rules.Rule(lambda n: n >= 0, "integers >= 2 (>= 0 with a method that couples)", each=True, skip_none=True),
        rules.no_repeats("no repeats (each value is a table column)", skip_none=True),
    )
    # Unpaired samples per space (``alignment``; the method ``Proposed (OT)``), crossed with n_paired.
    n_unpaired: tuple[int, ...] | None = rules.field(
        None,
        rules.non_empty("a non-empty list of integers >= 0", skip_none=True),
        rules.Rule(lambda n: n >= 0, "integers >= 0", each=True, skip_none=True),
        rules.no_repeats("no repeats (each value is a table column group)", skip_none=True),
    )


@dataclass(frozen=True)
class ExperimentSettings:
    name: str = rules.field("tables", rules.Rule(lambda v: re.fullmatch(NAME_PATTERN, v) is not None, _NAME))
    n_reps: int = rules.field(20, rules.at_least(1))
    seed: int = rules.field(0, rules.Rule(lambda v: 0 <= v <= SEED_MAX, f"an integer in [0, {SEED_MAX}] (32-bit seed)"))
    x64: bool = False
    methods: tuple[str, ...] = rules.field(
        defaults.DEFAULT_METHODS,
        rules.one_of(METHODS, f"each one of {list(METHODS)}", each=True),
        rules.non_empty("a non-empty list"),
        rules.no_repeats(),
    )
    sweep: SweepSettings = field(default_factory=SweepSettings)
    max_batch: int | None = rules.field(None, rules.Rule(lambda v: v is None or v >= 1, "null or >= 1"))
    # loop: one repetition after another (its outputs depend on its key and settings only); vmap: all of a
    # chunk's repetitions at once (faster on a GPU; float32 rounding then depends on a repetition's place in it)
    repetitions: str = rules.field("loop", rules.one_of(REPETITION_LAYOUTS))
    devices: str = rules.field(
        "1", rules.Rule(lambda v: v == "auto" or (v.isdigit() and int(v) >= 1), "'auto' or an integer >= 1")
    )
    figures: bool = True
    figure_format: str = rules.field("png", rules.one_of(FIGURE_FORMATS))  # the figures' file format


@dataclass(frozen=True)
class MappingSettings:
    expectation: str = rules.field("mean", rules.one_of(EXPECTATIONS))


@dataclass(frozen=True)
class FeatureSettings:
    kind: str = rules.field("onehot", rules.one_of(FEATURE_KINDS))
    rbf_width: float = rules.field(
        1.0,
        rules.Rule(lambda v: rules.real_in(v, *WIDTH_RANGE), f"a width in [{WIDTH_RANGE[0]:g}, {WIDTH_RANGE[1]:g}]"),
    )


@dataclass(frozen=True)
class Settings:
    """All Static settings of one run (hashable: usable as a jit static argument or a cache key)."""

    domain: Any
    experiment: ExperimentSettings = field(default_factory=ExperimentSettings)
    lscde: LSCDEConfig = field(default_factory=LSCDEConfig)
    reirl: REIRLConfig = field(default_factory=REIRLConfig)
    irl: IRLConfig = field(default_factory=IRLConfig)
    mapping: MappingSettings = field(default_factory=MappingSettings)
    features: FeatureSettings = field(default_factory=FeatureSettings)
    vi: VIConfig = field(default_factory=VIConfig)
    alignment: AlignmentConfig = field(default_factory=AlignmentConfig)


SECTIONS = {
    "experiment": ExperimentSettings,
    "lscde": LSCDEConfig,
    "reirl": REIRLConfig,
    "irl": IRLConfig,
    "mapping": MappingSettings,
    "features": FeatureSettings,
    "vi": VIConfig,
    "alignment": AlignmentConfig,
}


class Hypers(NamedTuple):
    """The run's traced values, per stage (docs/design.md 2): each stage config's ``Hyper`` (``jaxal.rules.split``).
    MCE's ``epsilon`` is REIRL's (``reirl.epsilon``): the batch sets it from ``reirl``."""

    lscde: LSCDEHyper  # sigma_grid [n_sigma], lambda_grid [n_lambda]
    reirl: REIRLHyper  # epsilon [], step_size [], gamma [] (the run's discount)
    irl: MCEHyper  # learning_rate [] (irl.mce_learning_rate)
    alignment: CouplingHyper  # epsilon [], fused_penalty [] (read only where a method couples)


def hypers(settings: Settings, dtype=np.float32) -> Hypers:
    """The run's traced values as NumPy arrays of ``dtype`` (the caller moves them to the device)."""
    return Hypers(*(rules.hyper_part(getattr(settings, name), dtype) for name in Hypers._fields))


# ---------------------------------------------------------------------------------------------------------
# Conversion from Hydra's DictConfig


# The field types a config dataclass (a domain's ``Config`` included) may use (docs/domains.md).
SUPPORTED_TYPES = ("bool", "int", "float", "str", "tuple[T, ...] of these", "tuple[tuple[T, ...], ...] of these",
                   "tuple[Any, ...]", "T | None of these", "a nested dataclass")


def _nested(hint) -> bool:
    """tuple[tuple[T, ...], ...] (or lists): a container of containers, which OmegaConf cannot type itself."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    return origin in (tuple, list) and bool(args) and typing.get_origin(args[0]) in (tuple, list)


@functools.cache
def _omegaconf_schema(cls):
    """``cls`` for OmegaConf: nested containers typed ``tuple[Any, ...]`` (their items are checked by
    ``_check_nested``); ``cls`` itself when it has none."""
    hints = typing.get_type_hints(cls)
    if not any(_nested(hints[f.name]) for f in dataclasses.fields(cls)):
        return cls
    fields = []
    for f in dataclasses.fields(cls):
        hint = tuple[Any, ...] if _nested(hints[f.name]) else hints[f.name]
        default = (dataclasses.field(default=f.default) if f.default is not dataclasses.MISSING
                   else dataclasses.field(default_factory=f.default_factory))
        fields.append((f.name, hint, default))
    return dataclasses.make_dataclass(cls.__name__, fields, frozen=True)


def _holdable(hint) -> bool:
    """Whether OmegaConf can hold a field of type ``hint`` (after ``_omegaconf_schema``)."""
    try:
        OmegaConf.structured(dataclasses.make_dataclass(
            "Probe", [("v", tuple[Any, ...] if _nested(hint) else hint, dataclasses.field(default=None))]))
    except OmegaConfBaseException:
        return False
    return True


def _check_nested(cls, plain: dict, prefix: str) -> None:
    """The items of every nested-container field of ``cls`` have the declared inner type."""
    hints = typing.get_type_hints(cls)
    kinds = {int: (int,), float: (int, float), str: (str,), bool: (bool,)}
    for f in dataclasses.fields(cls):
        hint, value = hints[f.name], plain.get(f.name)
        if not _nested(hint) or value is None:
            continue
        inner = typing.get_args(typing.get_args(hint)[0])
        allowed = kinds.get(inner[0]) if inner and inner[0] is not Any else None
        ok = isinstance(value, list | tuple) and all(
            isinstance(v, list | tuple) and (allowed is None or all(
                isinstance(x, allowed) and not (isinstance(x, bool) and bool not in allowed) for x in v))
            for v in value)
        if not ok:
            raise ConfigError(f"{prefix}.{f.name}", value, describe(hint))


def _freeze(cls, data: Any, prefix: str):
    """Build frozen dataclass ``cls`` from plain ``data`` (lists -> tuples), type-checked by OmegaConf."""
    _check_keys(cls, data, prefix)
    try:
        schema = _writable(OmegaConf.structured(_omegaconf_schema(cls)))
    except OmegaConfBaseException as err:  # the dataclass's own field types, not the user's values
        key = getattr(err, "full_key", None) or ""
        hints = typing.get_type_hints(cls)
        name = key if key in hints else next((f.name for f in dataclasses.fields(cls)
                                              if not _holdable(hints[f.name])), "")
        declared = str(hints[name]) if name else str(err).splitlines()[0]
        raise ConfigError(f"{prefix}.{name}".rstrip("."), declared,
                          f"{cls.__qualname__} declares a field type a config cannot hold; supported: "
                          f"{', '.join(SUPPORTED_TYPES)}") from None
    try:
        node = OmegaConf.merge(schema, OmegaConf.create(data if data is not None else {}))
        plain = OmegaConf.to_container(node, resolve=True)
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None) or ""
        msg = str(err).splitlines()[0]
        hint = _field_hint(cls, key)
        allowed = describe(hint) if hint is not None else msg
        raise ConfigError(f"{prefix}.{key}".rstrip("."), getattr(err, "value", None), allowed) from None
    _check_nested(cls, plain, prefix)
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
    """The ``DomainSpec`` of a registered domain (``jaxal.registry.get``), or a ConfigError listing the registered
    names."""
    from jaxal import registry

    return registry.get(name)


def _check(cond: bool, key: str, value: Any, allowed: str) -> None:
    if not cond:
        raise ConfigError(key, value, allowed)


def validate_common(s: Settings, n_paired_max: int, n_demos: int, horizon: int) -> None:
    """Rules shared by every domain (the domain adds its own, e.g. goals on the grid): the sections, the field
    rules of the domain's Config (``jaxal.rules``), and the sizes every domain has, given in its own terms
    (``n_paired_max``: the most paired samples of the run, a sweep's largest)."""
    validate_sections(s)
    if dataclasses.is_dataclass(s.domain):
        rules.check_fields(s.domain, "domain")
    e, lc = s.experiment, s.lscde
    _check(n_paired_max >= 2, "domain.n_paired", n_paired_max, "an integer >= 2")
    _check(n_demos >= 1, "domain.n_demos", n_demos, "an integer >= 1")
    _check(horizon >= 1, "domain.horizon", horizon, "an integer >= 1 (horizon > 0)")
    n_min = min(e.sweep.n_paired) if e.sweep.n_paired else n_paired_max
    # A coupled method's folds also hold its coupled pairs (docs/alignment.md), so a run with one may sweep fewer
    # paired samples than folds; a plain method's fit then leaves folds empty, as the coupling study did.
    from jaxal.core import methods

    _check(
        lc.n_folds <= n_min or methods.uses(e.methods, coupled=True), "lscde.n_folds", lc.n_folds,
        f"at most the number of paired samples ({n_min})"
    )


def validate_sections(s: Settings) -> None:
    """The rules that need nothing of the domain (``load`` checks them before importing the domain and JAX): each
    section's field rules (declared beside its fields), then the cross-field rules of the sections
    (``experiment.max_batch`` at most ``experiment.n_reps``; ``lscde.n_folds`` against the paired samples needs the
    domain, see ``validate_common``)."""
    for name in SECTIONS:
        rules.check_fields(getattr(s, name), name)
    e = s.experiment
    if e.max_batch is not None:  # a chunk larger than the batch is a typo for another value, not a cap
        _check(e.max_batch <= e.n_reps, "experiment.max_batch", e.max_batch,
               f"null or an integer in [1, experiment.n_reps = {e.n_reps}]")
    validate_alignment(s)


def validate_alignment(s: Settings) -> None:
    """The coupling's cross-field rules: ``Proposed (OT)`` needs a coupling kind, an unpaired sweep needs the
    method, and GW runs at least its minimum of outer iterations within its cap."""
    from jaxal.core import methods

    a, e = s.alignment, s.experiment
    coupled = methods.uses(e.methods, coupled=True)
    if coupled:
        _check(a.kind != "none", "alignment.kind", a.kind,
               f"gw or fgw: experiment.methods {[m for m in e.methods if methods.TABLE[m].coupled]} couple")
    if e.sweep.n_unpaired is not None:
        _check(coupled, "experiment.sweep.n_unpaired", list(e.sweep.n_unpaired),
               "null unless experiment.methods has a method that couples (Proposed (OT))")
    if e.sweep.n_paired is not None:
        # Fewer than 2 paired samples leave a plain mapping nothing to fit; a coupled method still has its
        # coupling's pairs (GW alone at 0 pairs, docs/alignment.md), so such a sweep point needs one.
        _check(min(e.sweep.n_paired) >= 2 or coupled, "experiment.sweep.n_paired", list(e.sweep.n_paired),
               "integers >= 2 (0 and 1 only with a method that couples, Proposed (OT))")
    _check(a.min_iters <= a.n_iters, "alignment.min_iters", a.min_iters,
           f"an integer in [0, alignment.n_iters = {a.n_iters}]")
    if coupled:
        # top_k pairs per row of the plan need as many learner samples at every point that couples.
        counts = [m for m in (e.sweep.n_unpaired or (a.n_unpaired,)) if m > 0]
        if counts:
            _check(a.top_k <= min(counts), "alignment.top_k", a.top_k,
                   f"an integer in [1, {min(counts)}] (the fewest unpaired samples a sweep point couples)")


def key_error(key: str, domains: Sequence[str]) -> str | None:
    """None when dotted ``key`` names a config key, section or nested mapping (of at least one of ``domains``);
    otherwise what is allowed where it goes wrong (the CLI checks overrides with it before Hydra does)."""
    from jaxal import registry

    parts = key.split(".")
    if parts[0] != "domain" and parts[0] not in SECTIONS:
        return f"not a config key; allowed: domain, {', '.join(SECTIONS)}"
    classes = [registry.get(d).Config for d in domains] if parts[0] == "domain" else [SECTIONS[parts[0]]]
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
    from jaxal import registry

    if str(name) not in registry.names():  # the name alone: no domain (and no JAX) is imported yet
        raise ConfigError("domain", name, f"allowed: {', '.join(registry.names())}")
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
    spec = registry.get(str(name))
    settings = Settings(domain=_freeze(spec.Config, dom, "domain"), **kwargs)
    spec.validate(settings)
    return settings
