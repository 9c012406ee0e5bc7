"""Validation rules declared beside their fields: ``n_reps: int = rules.field(20, rules.at_least(1))``.

A ``Rule`` knows its check and its allowed-text; ``check_fields`` walks a config dataclass (nested ones too) and
raises ``ConfigError(key, value, allowed)`` for the first rule a value breaks, in field order and, within a field,
in the order its rules are declared. Rules that relate several fields (n_folds <= n_paired, goals on the grid)
are not field rules: each config section keeps them in one explicit function.

A field also says where it goes in its stage's kernel (``split``): a static setting (a jit static argument: it
sets shapes, loop lengths or the program; changing it recompiles) or a traced one (``traced=True``: an array
argument, batchable, changing it does not recompile), as rejax marks ``pytree_node``.

Imports nothing heavy (NumPy, no JAX): ``config.load`` checks the sections' rules before any domain is imported,
and the stages' configs (``jaxal.core.*_config``) declare their fields with it.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

RULES = "rules"  # the dataclass field metadata keys: the rules, traced or static, the kernel's name of the field
TRACED = "traced"
KERNEL = "kernel"


class Rule(NamedTuple):
    """One rule of one field.

    check: value -> bool, True when allowed (for ``each``, called on every item).
    allowed: the 'allowed' text of the ConfigError.
    each: check every item of a list; the error names the first bad item.
    show: what the error shows as the value (default: the value itself, a tuple as a list).
    skip_none: a null value passes (an optional field, e.g. ``experiment.sweep.n_paired``).
    """

    check: Callable[[Any], bool]
    allowed: str
    each: bool = False
    show: Callable[[Any], Any] | None = None
    skip_none: bool = False

    def error(self, value: Any) -> tuple[Any, str] | None:
        """None when ``value`` passes, else (the value to show, the allowed text)."""
        if value is None and self.skip_none:
            return None
        if self.each:
            for item in value:
                if not self.check(item):
                    return item, self.allowed
            return None
        if self.check(value):
            return None
        shown = self.show(value) if self.show is not None else list(value) if isinstance(value, tuple) else value
        return shown, self.allowed


def field(default: Any = dataclasses.MISSING, *rules: Rule, default_factory: Any = dataclasses.MISSING,
          traced: bool = False, kernel: str | bool = True):
    """A dataclass field with its rules (``dataclasses.field`` with the rules in its metadata).

    traced: the kernel takes it as an array (its ``Hyper``), not as a static setting (its ``Static``).
    kernel: the kernel's name for it where that differs from the config key (``irl.mce_tol`` is MCE's ``tol``);
      False where the kernel does not take it (the stage's caller reads it from the config, e.g. ``irl.solvers``).
    """
    return dataclasses.field(default=default, default_factory=default_factory,
                             metadata={RULES: tuple(rules), TRACED: traced, KERNEL: kernel})


def field_rules(f: dataclasses.Field) -> tuple[Rule, ...]:
    return tuple(f.metadata.get(RULES, ()))


def declared(cls, prefix: str) -> dict[str, tuple[Rule, ...]]:
    """Every dotted key of dataclass ``cls`` (nested ones included) that declares rules -> its rules."""
    out = {}
    for f in dataclasses.fields(cls):
        key = f"{prefix}.{f.name}"
        nested = f.default_factory if f.default_factory is not dataclasses.MISSING else None
        if nested is not None and dataclasses.is_dataclass(nested):
            out.update(declared(nested, key))
        if field_rules(f):
            out[key] = field_rules(f)
    return out


def check_fields(obj: Any, prefix: str) -> None:
    """Raise ``ConfigError`` for the first declared rule a field of dataclass instance ``obj`` breaks, then for the
    first of its class's ``cross_field_rules`` (rules relating fields of the one section: each a function of
    ``obj`` giving None or (field name, value, allowed))."""
    from jaxal.errors import ConfigError

    for f in dataclasses.fields(obj):
        value, key = getattr(obj, f.name), f"{prefix}.{f.name}"
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            check_fields(value, key)
        for rule in field_rules(f):
            problem = rule.error(value)
            if problem is not None:
                raise ConfigError(key, problem[0], problem[1])
    for cross in getattr(type(obj), "cross_field_rules", ()):
        broken = cross(obj)
        if broken is not None:
            name, value, allowed = broken
            raise ConfigError(f"{prefix}.{name}", value, allowed)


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
        if item.startswith("a list of "):
            return "a list of lists of " + item[len("a list of "):]
        return "a list of " + {"an integer": "integers", "a number": "numbers", "a string": "strings"}.get(
            item, "values"
        )
    if type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return "null or " + (describe(rest[0]) if len(rest) == 1 else "a value")
    if dataclasses.is_dataclass(hint):
        return "a mapping with keys " + ", ".join(f.name for f in dataclasses.fields(hint))
    return "a value of the documented type"


_TYPES = {bool: (bool,), int: (int,), float: (int, float), str: (str,)}


def _typed(value: Any, hint: Any) -> bool:
    """Whether ``value`` has the type ``hint`` of a config field (bool, int, float, str, tuples and optionals of
    these); a type it cannot tell passes."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint in _TYPES:
        return isinstance(value, _TYPES[hint]) and (hint is bool or not isinstance(value, bool))
    if origin in (tuple, list):
        item = args[0] if args else Any
        return isinstance(value, tuple | list) and all(_typed(v, item) for v in value)
    if type(None) in args:
        return value is None or any(_typed(value, a) for a in args if a is not type(None))
    return True


def check_types(obj: Any, prefix: str) -> None:
    """Raise ``ConfigError`` for the first field of dataclass instance ``obj`` whose value has not its declared
    type (what OmegaConf checks for the command line; ``describe`` words it as the command line does)."""
    from jaxal.errors import ConfigError

    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if not _typed(value, hints[f.name]):
            shown = list(value) if isinstance(value, tuple) else value
            raise ConfigError(f"{prefix}.{f.name}", shown, describe(hints[f.name]))


# ---------------------------------------------------------------------------------------------------------
# A stage config -> its kernel's Static and Hyper


def _kernel_fields(cfg: Any, traced: bool) -> dict[str, Any]:
    out = {}
    for f in dataclasses.fields(cfg):
        name = f.metadata.get(KERNEL, True)
        if name is False or bool(f.metadata.get(TRACED, False)) != traced:
            continue
        out[f.name if name is True else name] = getattr(cfg, f.name)
    return out


def static_part(cfg: Any, **data: Any) -> Any:
    """The kernel's ``Static`` (``type(cfg).Static``) from the config's static fields and ``data``: the static values
    that depend on the data (LSCDE's ``fold_size``, MCE's ``horizon``)."""
    return type(cfg).Static(**_kernel_fields(cfg, traced=False), **data)


def hyper_part(cfg: Any, dtype: Any = np.float32, convert: Callable[[Any], Any] | None = None) -> Any:
    """The kernel's ``Hyper`` (``type(cfg).Hyper``): each traced field as a NumPy array of ``dtype`` (a list as a
    1-D array; the caller moves them to the device), or as ``convert`` makes it (the public API: a JAX array in
    the default float dtype, from values that may be traced)."""
    conv = convert if convert is not None else (lambda v: np.asarray(v, dtype))
    return type(cfg).Hyper(**{k: conv(v) for k, v in _kernel_fields(cfg, traced=True).items()})


def split(cfg: Any, dtype: Any = np.float32, convert: Callable[[Any], Any] | None = None,
          **data: Any) -> tuple[Any, Any]:
    """(Static, Hyper) of a stage config: ``static_part(cfg, **data)``, ``hyper_part(cfg, dtype, convert)``."""
    return static_part(cfg, **data), hyper_part(cfg, dtype, convert)


def traced_names(cls: Any) -> tuple[str, ...]:
    """The fields of config class ``cls`` that its kernel takes traced (``field(traced=True)``)."""
    return tuple(f.name for f in dataclasses.fields(cls) if f.metadata.get(TRACED, False))


# ---------------------------------------------------------------------------------------------------------
# The rules jaxal uses, by kind


def real_in(v: Any, lo: float, hi: float) -> bool:
    """A finite real number (not a bool) in [lo, hi]."""
    return isinstance(v, int | float) and not isinstance(v, bool) and bool(np.isfinite(v)) and lo <= v <= hi


def at_least(n: int, allowed: str | None = None) -> Rule:
    """An integer >= n."""
    return Rule(lambda v: v >= n, allowed or f"an integer >= {n}")


def one_of(choices: Sequence[str], allowed: str | None = None, each: bool = False) -> Rule:
    """One of ``choices`` ('each one of' for every item of a list)."""
    return Rule(lambda v: v in choices, allowed or f"one of {list(choices)}", each=each)


def non_empty(allowed: str, skip_none: bool = False) -> Rule:
    """A list with at least one item (the error shows the whole list)."""
    return Rule(lambda v: len(v) >= 1, allowed, skip_none=skip_none)


def no_repeats(allowed: str = "no repeats", skip_none: bool = False) -> Rule:
    return Rule(lambda v: len(set(v)) == len(v), allowed, skip_none=skip_none)


def tolerance(allowed: str = "a tolerance in (0, 1]") -> Rule:
    """A relative tolerance in (0, 1]."""
    return Rule(lambda v: real_in(v, 0.0, 1.0) and v > 0, allowed)


def positive_real(hi: float, allowed: str) -> Rule:
    """A finite real in (0, hi]."""
    return Rule(lambda v: real_in(v, 0.0, hi) and v > 0, allowed)
