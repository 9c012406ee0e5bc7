"""The reward estimators' settings (Algorithm 1, line 5; section ``irl`` of the config): which estimators run, and
MCE IRL's settings (docs/design.md 3.7) as one frozen dataclass whose fields carry their default, their rule and
whether the kernel takes them static or traced, with the kernel's ``MCEStatic`` / ``MCEHyper`` that
``jaxal.rules.split`` makes of it (MCE's config keys are prefixed ``mce_``; the kernel's names are not).

Imports no JAX: the config reads it at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, NamedTuple

from jaxal import rules
from jaxal.core import defaults

if TYPE_CHECKING:
    import jax

_SAFE = defaults.FLOAT32_SAFE


@dataclass(frozen=True)
class IRLConfig:
    """The reward estimators (Algorithm 1, line 5) and MCE IRL's settings (docs/design.md 3.7; measured on the
    grid in docs/design.md 3.7 and docs/bench.md 4b). ``split(cfg, horizon=H)`` gives MCE's (``MCEStatic``,
    ``MCEHyper``); its ``epsilon`` is REIRL's margin (``reirl.epsilon``), which the stage's caller sets."""

    Static: ClassVar[type]  # MCEStatic, MCEHyper below (their defaults are these fields')
    Hyper: ClassVar[type]

    # Each solver's rows sit in the same tables (MCE's methods suffixed " [MCE]"), on the same f_hat and samples.
    solvers: tuple[str, ...] = rules.field(
        ("reirl",),
        rules.one_of(defaults.SOLVERS, f"each one of {list(defaults.SOLVERS)}", each=True),
        rules.non_empty("a non-empty list"),
        rules.no_repeats(),
        kernel=False,
    )
    mce_n_iters: int = rules.field(1000, rules.at_least(1, "an integer >= 1 (the cap)"), kernel="n_iters")
    # stop: proximal-gradient norm <= tol |f_hat|
    mce_tol: float = rules.field(1e-3, rules.tolerance(), kernel="tol")
    mce_learning_rate: float = rules.field(
        0.3, rules.positive_real(_SAFE, f"a step in (0, {_SAFE:g}]"), traced=True, kernel="learning_rate"
    )
    mce_optimizer: str = rules.field("fista", rules.one_of(defaults.MCE_OPTIMIZERS), kernel="optimizer")
    # stop where theta / |theta| moved at most this over 25 iterations (an unbounded dual's ray); 0: off
    mce_direction_tol: float = rules.field(
        1e-3, rules.Rule(lambda v: rules.real_in(v, 0.0, 1.0), "a tolerance in [0, 1] (0 switches the rule off)"),
        kernel="direction_tol",
    )
    # eps |theta|_1 with eps = reirl.epsilon (REIRL's margin), eps |theta|^2 / 2, or none
    mce_penalty: str = rules.field("l1", rules.one_of(defaults.MCE_PENALTIES), kernel="penalty")


_D = IRLConfig


@dataclass(frozen=True)
class MCEStatic:
    """Static settings of MCE IRL (hashable jit static arguments: they set loop lengths and the program)."""

    horizon: int  # H, states per trajectory (the horizon of f_hat)
    n_iters: int = _D.mce_n_iters  # cap on the optimiser's iterations
    tol: float = _D.mce_tol  # stop: proximal-gradient norm <= tol |f_hat|
    optimizer: str = _D.mce_optimizer  # one of defaults.MCE_OPTIMIZERS
    penalty: str = _D.mce_penalty  # eps |theta|_1 (REIRL's margin), eps |theta|^2 / 2, or none
    direction_tol: float = _D.mce_direction_tol  # stop: theta / |theta| moved <= this over WINDOW iterations (0: off)


class MCEHyper(NamedTuple):
    """Traced settings of MCE IRL (batchable; changing them does not recompile)."""

    epsilon: jax.Array | None = None  # [] penalty weight (REIRL's margin eps for l1)
    learning_rate: jax.Array | None = None  # [] the optimiser's step


IRLConfig.Static, IRLConfig.Hyper = MCEStatic, MCEHyper
