"""Expert -> agent feature mappings behind one interface: LSCDE (the proposed method) and linear regression.

Both turn an expert feature vector x into agent reward features psi_hat(x) [K]:

* LSCDE, ``mean`` mode (the literal reading of Algorithm 1): psi(m(x)) with m(x) = E[y|x] of eq. (7);
* LSCDE, ``density`` mode: E_{p(y|x)}[psi(y)] under the LSCDE model in closed form (docs/design.md 3.2);
  both modes with eq. 5's shared width or with per-dimension widths (``bandwidth="per_dim"``);
* linear regression (sec. IV-C baseline): psi(A x + b), least squares on the paired samples.

The feature expectation of the demonstrations is then f_hat = (1/M) sum_m sum_t gamma^t psi_hat(x_{m,t}).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxal.core import features, lscde

EXPECTATIONS = ("mean", "density")
BANDWIDTHS = lscde.BANDWIDTHS


class Standardizer(NamedTuple):
    """Per-dimension affine units change fitted on the paired samples (identity when not standardising)."""

    x_mean: jax.Array  # [dx]
    x_scale: jax.Array  # [dx]
    y_mean: jax.Array  # [dy]
    y_scale: jax.Array  # [dy]


class LSCDEMapping(NamedTuple):
    """LSCDE fitted in standardised units, with the units change that maps its centres back."""

    model: lscde.LSCDEModel  # in standardised units
    cv: lscde.CVResult  # the shared (eq. 5) cross-validation
    units: Standardizer
    per_dim: lscde.PerDimResult | None = None  # the per-dimension search, when the model's widths come from it


class LinearMapping(NamedTuple):
    """y = A x + b fitted by (weighted) least squares."""

    A: jax.Array  # [dy, dx]
    b: jax.Array  # [dy]


def fit_standardizer(x: jax.Array, y: jax.Array, sample_weight: jax.Array, standardize: bool) -> Standardizer:
    """Mean and sd of each dimension over the valid paired samples (docs/design.md 3.1, "Units")."""
    if not standardize:
        return Standardizer(
            jnp.zeros(x.shape[-1], x.dtype),
            jnp.ones(x.shape[-1], x.dtype),
            jnp.zeros(y.shape[-1], y.dtype),
            jnp.ones(y.shape[-1], y.dtype),
        )
    wsum = jnp.maximum(jnp.sum(sample_weight), 1.0)

    def moments(z):
        mean = sample_weight @ z / wsum
        var = sample_weight @ (z - mean) ** 2 / wsum
        # A constant dimension keeps unit scale rather than dividing by zero.
        return mean, jnp.where(var > 0, jnp.sqrt(jnp.where(var > 0, var, 1.0)), 1.0)

    xm, xs = moments(x)
    ym, ys = moments(y)
    return Standardizer(xm, xs, ym, ys)


def fit_lscde_mapping(
    x: jax.Array,
    y: jax.Array,
    sample_weight: jax.Array,
    fold_ids: jax.Array,
    centre_idx: jax.Array,
    kernel_mask: jax.Array,
    sigma_grid: jax.Array,
    lambda_grid: jax.Array,
    n_folds: int,
    standardize: bool = False,
    mask_heldout_centres: bool = False,
    score: str = "nll",
    fold_size: int | None = None,
    bandwidth: str = "shared",
    scale_grid: jax.Array | None = None,
    n_passes: int = 2,
) -> LSCDEMapping:
    """Cross-validated LSCDE fit (Algorithm 1, line 3) on paired samples x [n, dx], y [n, dy].

    ``fold_size``: static bound on any fold's size, so each held-out score runs over its fold only
    (``lscde.cross_validate``). ``bandwidth``: ``shared`` (eq. 5's one sigma) or ``per_dim`` (then
    ``refine_per_dim`` with ``scale_grid`` and ``n_passes``).
    """
    if bandwidth not in BANDWIDTHS:
        raise ValueError(f"lscde.bandwidth={bandwidth!r} is not one of {BANDWIDTHS}")
    units = fit_standardizer(x, y, sample_weight, standardize)
    xs = (x - units.x_mean) / units.x_scale
    ys = (y - units.y_mean) / units.y_scale
    model, cv = lscde.cross_validate(
        xs,
        ys,
        sample_weight,
        fold_ids,
        centre_idx,
        kernel_mask,
        sigma_grid,
        lambda_grid,
        n_folds,
        mask_heldout_centres=mask_heldout_centres,
        score=score,
        fold_size=fold_size,
    )
    shared = LSCDEMapping(model, cv, units)
    if bandwidth == "shared":
        return shared
    if scale_grid is None:
        raise ValueError("bandwidth='per_dim' needs a scale_grid")
    return refine_per_dim(
        shared, x, y, sample_weight, fold_ids, centre_idx, kernel_mask, sigma_grid, lambda_grid, scale_grid,
        n_folds, n_passes, mask_heldout_centres=mask_heldout_centres, score=score, fold_size=fold_size,
    )


def refine_per_dim(
    shared: LSCDEMapping,
    x: jax.Array,
    y: jax.Array,
    sample_weight: jax.Array,
    fold_ids: jax.Array,
    centre_idx: jax.Array,
    kernel_mask: jax.Array,
    sigma_grid: jax.Array,
    lambda_grid: jax.Array,
    scale_grid: jax.Array,
    n_folds: int,
    n_passes: int = 2,
    mask_heldout_centres: bool = False,
    score: str = "nll",
    fold_size: int | None = None,
) -> LSCDEMapping:
    """The per-dimension mapping from a shared fit of the same data (``lscde.refine_per_dim``), in its units.

    The experiment fits the shared mapping once and refines it, so ``Proposed`` and ``Proposed (per-dim)`` see
    the same samples, folds, centres and shared optimum.
    """
    units = shared.units
    xs = (x - units.x_mean) / units.x_scale
    ys = (y - units.y_mean) / units.y_scale
    model, per_dim = lscde.refine_per_dim(
        xs, ys, sample_weight, fold_ids, centre_idx, kernel_mask, shared.cv, sigma_grid, lambda_grid, scale_grid,
        n_folds, n_passes, mask_heldout_centres=mask_heldout_centres, score=score, fold_size=fold_size,
    )
    return LSCDEMapping(model, shared.cv, units, per_dim)


def _weights_and_centres(mapping: LSCDEMapping, x: jax.Array):
    """Eq. (7)'s weights w(x) [b], the centres v [b, dy] in original units, and whether it fell back."""
    u = mapping.units
    w, fallback = lscde.mixture_weights(mapping.model, (x - u.x_mean) / u.x_scale)
    return w, mapping.model.v * u.y_scale + u.y_mean, fallback


def lscde_conditional_mean(mapping: LSCDEMapping, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """m(x) of eq. (7) in the agent space's original units -> ([dy], fallback [] bool)."""
    w, v, fallback = _weights_and_centres(mapping, x)
    return w @ v, fallback


def lscde_psi(
    kind: str, fmap: features.FeatureMap, mapping: LSCDEMapping, x: jax.Array, expectation: str
) -> tuple[jax.Array, jax.Array]:
    """psi_hat(x) [K] for one expert feature vector under the LSCDE mapping, and whether it fell back."""
    if expectation not in EXPECTATIONS:
        raise ValueError(f"mapping.expectation={expectation!r} is not one of {EXPECTATIONS}")
    w, v, fallback = _weights_and_centres(mapping, x)
    mean_psi = features.psi(kind, fmap, w @ v)
    if expectation == "mean":
        return mean_psi, fallback
    sigma = lscde.agent_widths(mapping.model) * mapping.units.y_scale
    dens = features.expected_psi_gaussian_mixture(kind, fmap, w, v, sigma)
    # A density that underflows at every agent state falls back to the mean mode's nearest state.
    empty = ~(jnp.sum(jnp.abs(dens)) > 0)
    return jnp.where(empty, mean_psi, dens), fallback | empty


def fit_linear(x: jax.Array, y: jax.Array, sample_weight: jax.Array) -> LinearMapping:
    """Weighted least squares y ~ A x + b (sec. IV-C's baseline; padded samples have weight 0).

    ``lstsq`` returns the minimum-norm solution, so degenerate samples (all identical) still give finite A, b.
    """
    design = jnp.concatenate([x, jnp.ones((x.shape[0], 1), x.dtype)], axis=1)
    sw = jnp.sqrt(sample_weight)[:, None]
    coef, *_ = jnp.linalg.lstsq(design * sw, y * sw)
    return LinearMapping(A=coef[:-1].T, b=coef[-1])


def linear_psi(kind: str, fmap: features.FeatureMap, mapping: LinearMapping, x: jax.Array) -> jax.Array:
    """psi(A x + b) [K] for one expert feature vector."""
    return features.psi(kind, fmap, mapping.A @ x + mapping.b)


def lscde_feature_expectation(
    kind: str,
    fmap: features.FeatureMap,
    mapping: LSCDEMapping,
    x_demos: jax.Array,
    gamma: jax.Array,
    expectation: str,
) -> tuple[jax.Array, jax.Array]:
    """f_hat of eq. (7) generalised to psi: demonstrations x_demos [M, H, dx] -> ([K], n_fallbacks [])."""
    flat = x_demos.reshape(-1, x_demos.shape[-1])
    psi_flat, fallback = jax.vmap(lambda xi: lscde_psi(kind, fmap, mapping, xi, expectation))(flat)
    psi_demos = psi_flat.reshape(x_demos.shape[:2] + psi_flat.shape[-1:])
    return features.feature_expectation(psi_demos, gamma), jnp.sum(fallback).astype(jnp.int32)


def linear_feature_expectation(
    kind: str, fmap: features.FeatureMap, mapping: LinearMapping, x_demos: jax.Array, gamma: jax.Array
) -> jax.Array:
    """f_hat under the linear-regression mapping: x_demos [M, H, dx] -> [K]."""
    flat = x_demos.reshape(-1, x_demos.shape[-1])
    psi_flat = jax.vmap(lambda xi: linear_psi(kind, fmap, mapping, xi))(flat)
    return features.feature_expectation(psi_flat.reshape(x_demos.shape[:2] + psi_flat.shape[-1:]), gamma)
