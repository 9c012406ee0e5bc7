"""The REIRL stage's settings (Algorithm 1, line 5; section ``reirl`` of the config): one frozen dataclass whose
fields carry their default, their rule and whether the kernel takes them static or traced, and the kernel's
``REIRLStatic`` / ``REIRLHyper`` that ``jaxal.rules.split`` makes of it.

``reirl.gamma`` is the run's discount: the trajectories' feature counts, the demonstrations' f_hat and forward RL
read it too (``REIRLHyper.gamma``; REIRL's kernel itself gets counts already discounted).

Imports no JAX: the config reads it at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, NamedTuple

from jaxal import rules
from jaxal.core import defaults

if TYPE_CHECKING:
    import jax

# How vmapped instances that share F run: "fold" (one loop over a [B, K] x [K, N] product per step, until the
# slowest of the B has stopped), "map" (lax.map: each instance its own loop of [chunk, K] x [K, N] products),
# "fold_inner" (the innermost vmapped axis folded, every outer axis looped) or "auto": "fold_inner" for a dense F,
# whose product reads F once for the whole group, and "map" for ``VisitCounts``, whose gathers share nothing.
BATCH_LAYOUTS = ("auto", "fold", "fold_inner", "map")
_SAFE = defaults.FLOAT32_SAFE


@dataclass(frozen=True)
class REIRLConfig:
    """Settings of REIRL (paper sec. III-D, IV-A; docs/design.md 3.3, docs/reference.md). ``split(cfg)`` gives
    the kernel's (``REIRLStatic``, ``REIRLHyper``)."""

    Static: ClassVar[type]  # REIRLStatic, REIRLHyper below (their defaults are these fields')
    Hyper: ClassVar[type]

    gamma: float = rules.field(0.98, rules.Rule(lambda v: 0.0 <= v < 1.0, "a discount rate in [0, 1)"), traced=True)
    epsilon: float = rules.field(
        0.05, rules.Rule(lambda v: rules.real_in(v, 0.0, _SAFE), f"a margin in [0, {_SAFE:g}]"), traced=True
    )
    n_samples: int = rules.field(1000, rules.at_least(1))  # sampled trajectories (the stage draws them)
    n_iters: int = rules.field(1000, rules.at_least(1, "an integer >= 1 (the cap)"))
    step_size: float = rules.field(1.0, rules.positive_real(_SAFE, f"a step in (0, {_SAFE:g}]"), traced=True)
    max_backtracks: int = rules.field(12, rules.Rule(lambda v: 0 <= v <= 60, "an integer in [0, 60]"))
    # Line-search candidates per [chunk, K] x [K, N] product: on the grid's 15 vmapped instances, 4 at a time took
    # 1.07 products an iteration (the plain ladder, one halving per product, took 3.5, as the vmapped loop waits
    # for the slowest instance); measured in docs/bench.md.
    ladder_chunk: int = rules.field(4, rules.Rule(lambda v: 1 <= v <= 61, "an integer in [1, 61]"))
    # stop: proximal-gradient mapping norm <= tol |f_hat| (bounded dual; measured in docs/convergence.md)
    tol: float = rules.field(1e-5, rules.tolerance())
    # stop: |theta/|theta|| moved <= this over a window (unbounded dual)
    direction_tol: float = rules.field(1e-3, rules.tolerance())
    window: int = rules.field(25, rules.at_least(1))  # iterations between direction checks
    accelerate: bool = rules.field(True)  # FISTA with adaptive restart; false = plain proximal gradient
    until_converged: bool = rules.field(True)  # false: exactly n_iters iterations (the fixed-count algorithm)
    # how vmapped instances sharing F run (``BATCH_LAYOUTS``): speed only, the numbers are the plain vmap's up to
    # the rounding of a product over more rows
    batch_layout: str = rules.field("auto", rules.one_of(BATCH_LAYOUTS))


_D = REIRLConfig


@dataclass(frozen=True)
class REIRLStatic:
    """Static settings of REIRL (hashable: they set loop lengths and the program's structure, so they are jit
    static arguments and changing one recompiles)."""

    n_iters: int = _D.n_iters  # cap on the iterations
    max_backtracks: int = _D.max_backtracks  # halvings of the initial step per iteration at most
    ladder_chunk: int = _D.ladder_chunk  # line-search candidates per [chunk, K] x [K, N] product (speed only)
    tol: float = _D.tol  # gradient rule: proximal-gradient mapping norm <= tol |f_hat| (> 0)
    direction_tol: float = _D.direction_tol  # direction rule: theta / |theta| moved <= this over a window (> 0)
    window: int = _D.window  # iterations between direction checks
    accelerate: bool = _D.accelerate  # FISTA with adaptive restart (True) or plain proximal gradient
    until_converged: bool = _D.until_converged  # False runs exactly n_iters iterations (the fixed-count algorithm)
    n_samples: int = _D.n_samples  # sampled trajectories behind F (the stage's, not the kernel's)
    batch_layout: str = _D.batch_layout  # one of BATCH_LAYOUTS (``reirl.reirl``'s batching rule)


class REIRLHyper(NamedTuple):
    """Traced settings of REIRL (a pytree of arrays: batchable, changing them does not recompile)."""

    epsilon: jax.Array  # [] margin eps of eq. (1)
    step_size: jax.Array  # [] initial step t0 of every iteration's line search
    gamma: jax.Array | None = None  # [] the run's discount (features, f_hat, forward RL; not read by the kernel)


REIRLConfig.Static, REIRLConfig.Hyper = REIRLStatic, REIRLHyper
