"""Forward RL's settings (Algorithm 1, line 6; section ``vi`` of the config): value iteration's cap and tolerance,
static (jit static arguments of ``jaxal.core.mdp``'s solvers, which take them as two numbers).

Imports no JAX: the config reads it at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass

from jaxal import rules


@dataclass(frozen=True)
class VIConfig:
    """Value iteration's settings (docs/reference.md)."""

    n_sweeps: int = rules.field(1000, rules.at_least(1, "an integer >= 1 (the cap)"))  # the cap
    tol: float = rules.field(1e-6, rules.tolerance())  # stop: max|V_n - V_(n-1)| <= tol max|V_n|
