"""Validation rules declared beside their fields (jaxal.rules): how a rule reports, and that the
"Bad input" table of docs/reference.md lists every key that declares one."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from jaxal import config, registry, rules
from tests.test_bad_input import BUILT_IN, _reference_keys


@dataclass(frozen=True)
class Inner:
    sizes: tuple[int, ...] | None = rules.field(
        None, rules.non_empty("a non-empty list", skip_none=True),
        rules.Rule(lambda n: n >= 2, "integers >= 2", each=True, skip_none=True),
    )


@dataclass(frozen=True)
class Outer:
    count: int = rules.field(3, rules.at_least(1))
    kind: str = rules.field("a", rules.one_of(("a", "b")))
    goals: tuple = rules.field((1,), rules.Rule(lambda v: len(v) <= 2, "at most 2", show=len))
    inner: Inner = rules.field(default_factory=Inner)
    free: float = 0.5


@pytest.mark.parametrize("kwargs, message", [
    ({"count": 0}, "invalid config: top.count=0: an integer >= 1"),
    ({"kind": "c"}, "invalid config: top.kind='c': one of ['a', 'b']"),
    ({"goals": (1, 2, 3)}, "invalid config: top.goals=3: at most 2"),  # shown through ``show``
    ({"inner": Inner(sizes=())}, "invalid config: top.inner.sizes=[]: a non-empty list"),  # a tuple shown as a list
    ({"inner": Inner(sizes=(4, 1, 0))}, "invalid config: top.inner.sizes=1: integers >= 2"),  # the first bad item
    ({"count": 0, "kind": "c"}, "invalid config: top.count=0: an integer >= 1"),  # field order
])
def test_rules__check_fields_names_the_key_the_value_and_what_is_allowed(kwargs, message):
    with pytest.raises(config.ConfigError) as err:
        rules.check_fields(Outer(**kwargs), "top")
    assert str(err.value) == message


def test_rules__a_valid_instance_and_null_optionals_pass():
    rules.check_fields(Outer(), "top")
    rules.check_fields(Outer(inner=Inner(sizes=(2, 3))), "top")


def test_rules__declared_lists_nested_keys_with_their_rules():
    found = rules.declared(Outer, "top")
    assert list(found) == ["top.count", "top.kind", "top.goals", "top.inner.sizes"]
    assert [r.allowed for r in found["top.inner.sizes"]] == ["a non-empty list", "integers >= 2"]
    assert "experiment.sweep.n_paired" in rules.declared(config.ExperimentSettings, "experiment")


def test_rules__every_key_with_a_rule_is_in_the_reference_table():
    keyed = set()
    for section, cls in config.SECTIONS.items():
        keyed |= set(rules.declared(cls, section))
    for name in BUILT_IN:
        keyed |= set(rules.declared(registry.get(name).Config, "domain"))
    assert {"experiment.sweep.n_paired", "reirl.gamma", "domain.goals", "domain.eval_steps"} <= keyed
    missing = keyed - _reference_keys()
    assert not missing, f"docs/reference.md 'Bad input' table lacks {sorted(missing)}"
