"""The coupling stage's settings (section ``alignment`` of the config; docs/alignment.md): which optimal-transport
problem couples the unpaired samples, how many there are, its epsilon and anchor weight (traced), its solvers'
caps and tolerances (static), and the kernel's ``CouplingStatic`` / ``CouplingHyper`` that ``jaxal.rules.split``
makes of it (``jaxal.core.coupling``).

Beyond the paper: ``kind: none`` (the default) runs no coupling, and every program is the one it always was.

Imports no JAX: the config reads it at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, NamedTuple

from jaxal import rules

if TYPE_CHECKING:
    import jax

KINDS = ("none", "gw", "fgw")  # alignment.kind; the coupling kernel solves the last two (coupling.KINDS)
EPSILON_RANGE = (1e-8, 1e6)  # epsilon in units of the normalised costs (their mean is 1)
PENALTY_MAX = 1e6


@dataclass(frozen=True)
class AlignmentConfig:
    """Settings of the coupling of unpaired samples (docs/alignment.md, docs/reference.md). ``split(cfg,
    kind=cfg.kind)`` gives the kernel's (``CouplingStatic``, ``CouplingHyper``)."""

    Static: ClassVar[type]  # CouplingStatic, CouplingHyper below (their defaults are these fields')
    Hyper: ClassVar[type]

    # none: no coupling (the method ``Proposed (OT)`` refuses it); gw: Gromov-Wasserstein; fgw: fused with the
    # anchors' distance profiles
    kind: str = rules.field("none", rules.one_of(KINDS), kernel=False)
    # unpaired samples drawn per space and repetition (a sweep's ``experiment.sweep.n_unpaired`` overrides it)
    n_unpaired: int = rules.field(500, rules.at_least(0, "an integer >= 0"), kernel=False)
    epsilon: float = rules.field(
        0.01, rules.Rule(lambda v: rules.real_in(v, *EPSILON_RANGE),
                          f"a number in [{EPSILON_RANGE[0]:g}, {EPSILON_RANGE[1]:g}] (> 0)"), traced=True)
    fused_penalty: float = rules.field(
        1.0, rules.Rule(lambda v: rules.real_in(v, 0.0, PENALTY_MAX), f"a number in [0, {PENALTY_MAX:g}]"),
        traced=True)
    # pairs read off each unpaired expert sample's row of the plan (its k heaviest learner samples)
    top_k: int = rules.field(3, rules.at_least(1), kernel=False)
    n_iters: int = rules.field(50, rules.at_least(1, "an integer >= 1 (the cap)"))
    min_iters: int = rules.field(5, rules.at_least(0, "an integer >= 0"))  # and at most n_iters: validate
    tol: float = rules.field(1e-4, rules.tolerance())
    sinkhorn_iters: int = rules.field(2000, rules.at_least(1, "an integer >= 1 (the cap)"))
    sinkhorn_tol: float = rules.field(1e-3, rules.tolerance())


_D = AlignmentConfig


@dataclass(frozen=True)
class CouplingStatic:
    """Static settings of the coupling (hashable: loop lengths and the problem's structure)."""

    kind: str = "fgw"  # gw (no anchor term) | fgw (fused with the anchors' distance profiles)
    n_iters: int = _D.n_iters  # cap on GW's outer iterations (each a Sinkhorn solve of the linearised problem)
    min_iters: int = _D.min_iters  # outer iterations always run (GW's first linearisations move the plan most)
    tol: float = _D.tol  # stop when the linearised cost changes by <= tol (relative) between two outer iterations
    sinkhorn_iters: int = _D.sinkhorn_iters  # cap on each inner Sinkhorn solve
    sinkhorn_tol: float = _D.sinkhorn_tol  # Sinkhorn's marginal error (l1) at which an inner solve has converged


class CouplingHyper(NamedTuple):
    """Traced values of the coupling."""

    epsilon: jax.Array  # [] entropic regulariser, in units of the normalised costs (> 0)
    fused_penalty: jax.Array  # [] alpha, the anchor term's weight beside the GW term


def coupling_static(cfg: AlignmentConfig) -> CouplingStatic:
    """The kernel's static settings of a config whose kind couples (gw | fgw)."""
    return rules.static_part(cfg, kind=cfg.kind)


AlignmentConfig.Static, AlignmentConfig.Hyper = CouplingStatic, CouplingHyper
