"""The LSCDE stage's settings (Algorithm 1, line 3; section ``lscde`` of the config): one frozen dataclass whose
fields carry their default, their rule and whether the kernel takes them static or traced, and the kernel's
``LSCDEStatic`` / ``LSCDEHyper`` that ``jaxal.rules.split`` makes of it.

Imports no JAX: the config reads it at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, NamedTuple

from jaxal import rules
from jaxal.core import defaults

if TYPE_CHECKING:
    import jax

_SIGMA = (f"Gaussian widths in [{defaults.SIGMA_RANGE[0]:g}, {defaults.SIGMA_RANGE[1]:g}] (in the units the fit "
          "works in)")
_LAMBDA = f"ridge regularisers in [{defaults.LAMBDA_RANGE[0]:g}, {defaults.LAMBDA_RANGE[1]:g}]"
_SCALES = (f"two scales [low, high] with {defaults.SCALE_RANGE[0]:g} <= low <= 1 <= high <= "
           f"{defaults.SCALE_RANGE[1]:g} (multiples of the shared sigma)")


def _scale_range(v) -> bool:
    return (len(v) == 2 and all(rules.real_in(b, *defaults.SCALE_RANGE) for b in v) and v[0] <= 1.0 <= v[1])


@dataclass(frozen=True)
class LSCDEConfig:
    """Settings of the LSCDE fit (paper sec. IV-A; docs/reference.md). ``split(cfg, fold_size=...)`` gives the
    kernel's (``LSCDEStatic``, ``LSCDEHyper``)."""

    Static: ClassVar[type]  # LSCDEStatic, LSCDEHyper below (their defaults are these fields')
    Hyper: ClassVar[type]

    # b = min(n_kernels, n_paired): more kernels than samples is capped, not an error
    n_kernels: int = rules.field(100, rules.at_least(1))
    n_folds: int = rules.field(5, rules.at_least(2))  # and at most n_paired: config.validate_common
    sigma_grid: tuple[float, ...] = rules.field(
        defaults.SIGMA_GRID,
        rules.non_empty("a non-empty list of values > 0"),
        rules.Rule(lambda v: rules.real_in(v, *defaults.SIGMA_RANGE), _SIGMA, each=True),
        traced=True,
    )
    lambda_grid: tuple[float, ...] = rules.field(
        defaults.LAMBDA_GRID,
        rules.non_empty("a non-empty list of values > 0"),
        rules.Rule(lambda v: rules.real_in(v, *defaults.LAMBDA_RANGE), _LAMBDA, each=True),
        traced=True,
    )
    score: str = rules.field("nll", rules.one_of(defaults.LSCDE_SCORES))
    cv_mask_heldout_centres: bool = rules.field(False, kernel="mask_heldout_centres")
    standardize: bool = rules.field(False)
    # Proposed / Proposed (density): eq. 5's one sigma, or per-dimension widths
    bandwidth: str = rules.field("shared", rules.one_of(defaults.BANDWIDTHS))
    # The per-dimension width search (Proposed (per-dim), bandwidth=per_dim; lscde.refine_per_dim): passes over the
    # dx + dy + 1 coordinates (log widths, log lambda), the first step and the tolerance in decades, and the
    # bounds of the scales s_d = sigma_d / sigma* (the widths they give are clipped to SIGMA_RANGE).
    per_dim_passes: int = rules.field(defaults.PER_DIM_PASSES, rules.at_least(1))
    per_dim_step: float = rules.field(defaults.PER_DIM_STEP, rules.positive_real(6.0, "a step in decades in (0, 6]"))
    per_dim_tol: float = rules.field(defaults.PER_DIM_TOL, rules.positive_real(6.0, "a tolerance in decades in (0, 6]"))
    per_dim_scale_range: tuple[float, ...] = rules.field(
        defaults.PER_DIM_SCALE_RANGE, rules.Rule(_scale_range, _SCALES))

    @staticmethod
    def _tol_within_step(c: LSCDEConfig):
        # A tolerance above the first step would end the search before its first move.
        if c.per_dim_tol > c.per_dim_step:
            return "per_dim_tol", c.per_dim_tol, f"a tolerance in (0, lscde.per_dim_step = {c.per_dim_step:g}]"
        return None

    cross_field_rules: ClassVar[tuple] = (_tol_within_step,)


_D = LSCDEConfig


@dataclass(frozen=True)
class LSCDEStatic:
    """Static settings of the LSCDE fit and its cross-validation (hashable: they set shapes and loop lengths, so
    they are jit static arguments and changing one recompiles)."""

    n_folds: int = _D.n_folds  # cross-validation folds
    # Bound on the samples of any one fold (padding included), or None. Given, each fold's held-out score runs
    # over its own samples, gathered (n / n_folds of them), instead of over all n samples with weight 0 outside
    # the fold: the same score, 1/n_folds of the work. Folds by index (i % n_folds, shuffled or not) hold at most
    # ceil(n / n_folds) (``fold_size``); a fold larger than ``fold_size`` would lose samples.
    fold_size: int | None = None
    # fit on per-dimension standardised features (``mapping``; docs/design.md 3.1)
    standardize: bool = _D.standardize
    mask_heldout_centres: bool = _D.cv_mask_heldout_centres  # drop, in each fold, the kernels centred held out
    score: str = _D.score  # held-out score: one of defaults.LSCDE_SCORES
    per_dim_passes: int = _D.per_dim_passes  # the per-dimension search's passes over its coordinates
    per_dim_step: float = _D.per_dim_step  # its first step, in decades
    per_dim_tol: float = _D.per_dim_tol  # a coordinate whose step fell below this (decades) is done
    per_dim_scale_range: tuple[float, ...] = _D.per_dim_scale_range  # bounds of s_d = sigma_d / sigma*
    n_kernels: int = _D.n_kernels  # the most kernels b (the stage uses min(n_kernels, n))
    bandwidth: str = _D.bandwidth  # the proposed mapping's widths: eq. 5's one sigma, or per-dimension widths


class LSCDEHyper(NamedTuple):
    """Traced candidate values of the LSCDE fit (a pytree of arrays: changing them does not recompile)."""

    sigma_grid: jax.Array  # [n_sigma] kernel widths (eq. 5)
    lambda_grid: jax.Array  # [n_lambda] ridge regularisers


def fold_size(n: int, n_folds: int) -> int:
    """The most samples of a fold when n samples are split into folds by index (shuffled or not): ceil(n / n_folds)
    (``LSCDEStatic.fold_size``)."""
    return -(-n // n_folds)


LSCDEConfig.Static, LSCDEConfig.Hyper = LSCDEStatic, LSCDEHyper
