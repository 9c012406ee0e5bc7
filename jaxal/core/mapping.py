"""Expert -> agent feature mappings behind one interface: LSCDE (the proposed method) and linear regression.

Both turn an expert feature vector x into agent reward features psi_hat(x) [K]:

* LSCDE, ``mean`` mode (the literal reading of Algorithm 1): psi(m(x)) with m(x) = E[y|x] of eq. (7);
* LSCDE, ``density`` mode: E_{p(y|x)}[psi(y)] under the LSCDE model in closed form (docs/design.md 3.2);
  both modes with eq. 5's shared width or with per-dimension widths (``bandwidth="per_dim"``);
* linear regression (sec. IV-C baseline): psi(A x + b), least squares on the paired samples.

The feature expectation of the demonstrations is then f_hat = (1/M) sum_m sum_t gamma^t psi_hat(x_{m,t}).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxal.core import defaults, features, lscde
from jaxal.core.reirl_config import REIRLConfig

EXPECTATIONS = defaults.EXPECTATIONS


class Standardizer(NamedTuple):
    """Per-dimension affine units change fitted on the paired samples (identity when not standardising)."""

    x_mean: jax.Array  # [dx]
    x_scale: jax.Array  # [dx]
    y_mean: jax.Array  # [dy]
    y_scale: jax.Array  # [dy]


class LSCDEMapping(NamedTuple):
    """A fitted LSCDE model of p(y|x) (paper eq. 3-5), with its cross-validation record and units change.

    Fields:
      model: ``lscde.LSCDEModel`` (alpha [b], centres u [b, dx] and v [b, dy], kernel_mask [b], sigma [] or
        [dx + dy], lam []), in the (possibly standardised) units the fit worked in.
      cv: ``lscde.CVResult``, the shared (eq. 5) cross-validation (scores [n_sigma, n_lambda], chosen indices,
        whether each is at an edge).
      units: ``Standardizer`` (per-dimension means and scales; identity without standardising).
      per_dim: ``lscde.PerDimResult`` when the model's widths come from the per-dimension search, else None.
    """

    model: lscde.LSCDEModel
    cv: lscde.CVResult
    units: Standardizer
    per_dim: lscde.PerDimResult | None = None

    @property
    def sigma(self) -> jax.Array:
        """[] the chosen Gaussian width, or [dx + dy] per-dimension widths (in the fit's units)."""
        return self.model.sigma

    @property
    def lam(self) -> jax.Array:
        """[] the chosen ridge regulariser lambda."""
        return self.model.lam

    def conditional_mean(self, x: jax.Array) -> jax.Array:
        """m(x) = E[y|x] = sum_j w_j(x) v_j (eq. 7 before the average over demonstration samples).

        Args:
          x: [..., dx] expert features.
        Returns:
          [..., dy] the conditional mean in the agent space's original units.
        """
        return _lscde_mean(self, features.as_float(x))[0]

    def fallbacks(self, x: jax.Array) -> jax.Array:
        """Whether the model has no mass near x, so eq. 7 falls back to the nearest centre: [..., dx] -> [...]."""
        return _lscde_mean(self, features.as_float(x))[1]

    def density(self, x: jax.Array, y: jax.Array) -> jax.Array:
        """p(y|x) = alpha^T phi(x, y) / Z(x) (eq. 4-6), a density over y in the agent space's original units.

        Args:
          x: [..., dx] expert features; y: [..., dy] agent features (leading axes broadcast).
        Returns:
          [...] p(y|x) (0 where the model has no mass near x).
        """
        return _lscde_density(self, features.as_float(x), features.as_float(y))

    def feature_expectation(
        self, demos_x: jax.Array, feats: features.Features, gamma=REIRLConfig.gamma, expectation: str = "mean"
    ) -> jax.Array:
        """The demonstrations' feature expectation in the agent space (eq. 7, generalised to psi; docs/design.md 3.2).

        f_hat = (1/M) sum_m sum_{t<H} gamma^t psi_hat(x_{m,t}), discounted and not normalised (sec. II), with
        psi_hat(x) = psi(m(x)) for ``expectation="mean"`` (Algorithm 1 read literally) or E_{p(y|x)} psi(y) in
        closed form for ``"density"``.

        Args:
          demos_x: [M, H, dx] expert demonstrations in the expert feature space.
          feats: reward features psi of the agent space.
          gamma: [] discount rate.
          expectation: ``"mean"`` or ``"density"`` (static).
        Returns:
          [K] f_hat.
        """
        return _lscde_feature_expectation(self, features.as_float(demos_x), feats, features.as_float(gamma),
                                          expectation)[0]


class LinearMapping(NamedTuple):
    """y = A x + b fitted by (weighted) least squares on the paired samples (the paper's sec. IV-C baseline).

    Fields:
      A: [dy, dx]; b: [dy].
    """

    A: jax.Array
    b: jax.Array

    def conditional_mean(self, x: jax.Array) -> jax.Array:
        """A x + b: [..., dx] -> [..., dy]."""
        return features.as_float(x) @ self.A.T + self.b

    def feature_expectation(
        self, demos_x: jax.Array, feats: features.Features, gamma=REIRLConfig.gamma, expectation: str = "mean"
    ) -> jax.Array:
        """f_hat = (1/M) sum_m sum_t gamma^t psi(A x_{m,t} + b) -> [K] (``expectation`` must be ``"mean"``)."""
        if expectation != "mean":
            raise ValueError(f"a linear mapping has no density: expectation={expectation!r}; use 'mean'")
        return linear_feature_expectation(feats.kind, feats.fmap, self, features.as_float(demos_x),
                                          features.as_float(gamma))


def fit_standardizer(x: jax.Array, y: jax.Array, sample_weight: jax.Array, standardize: bool) -> Standardizer:
    """Mean and sd of each dimension over the valid paired samples (docs/design.md 3.1, "Units")."""
    if not standardize:
        return Standardizer(
            jnp.zeros(x.shape[-1], x.dtype),
            jnp.ones(x.shape[-1], x.dtype),
            jnp.zeros(y.shape[-1], y.dtype),
            jnp.ones(y.shape[-1], y.dtype),
        )
    xm, xs = weighted_moments(x, sample_weight)
    ym, ys = weighted_moments(y, sample_weight)
    return Standardizer(xm, xs, ym, ys)


def weighted_moments(z: jax.Array, sample_weight: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Each dimension's weighted mean and sd over the samples z [n, d] (``fit_standardizer``'s units)."""
    mean, var = lscde.weighted_moments(z, sample_weight)
    # A constant dimension keeps unit scale rather than dividing by zero.
    return mean, jnp.where(var > 0, jnp.sqrt(jnp.where(var > 0, var, 1.0)), 1.0)


def _standardised(units: Standardizer, data: lscde.LSCDEData) -> lscde.LSCDEData:
    return data._replace(x=(data.x - units.x_mean) / units.x_scale, y=(data.y - units.y_mean) / units.y_scale)


def fit_lscde_mapping(data: lscde.LSCDEData, hyper: lscde.LSCDEHyper, static: lscde.LSCDEStatic) -> LSCDEMapping:
    """Cross-validated LSCDE fit with eq. 5's shared width (Algorithm 1, line 3) on paired samples ``data``
    (x [n, dx], y [n, dy]), in standardised units when ``static.standardize`` (``lscde.cross_validate``)."""
    units = fit_standardizer(data.x, data.y, data.sample_weight, static.standardize)
    model, cv = lscde.cross_validate(_standardised(units, data), hyper, static)
    return LSCDEMapping(model, cv, units)


def refine_per_dim(
    shared: LSCDEMapping, data: lscde.LSCDEData, hyper: lscde.LSCDEHyper, static: lscde.LSCDEStatic
) -> LSCDEMapping:
    """The per-dimension mapping from a shared fit of the same data (``lscde.refine_per_dim``), in its units.

    The experiment fits the shared mapping once and refines it (``jaxal.core.pipeline.fit_mappings``), so
    ``Proposed`` and ``Proposed (per-dim)`` see the same samples, folds, centres and shared optimum.
    """
    model, per_dim = lscde.refine_per_dim(_standardised(shared.units, data), shared.cv, hyper, static)
    return LSCDEMapping(model, shared.cv, shared.units, per_dim)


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


# The methods' jitted kernels (one compilation per shape).


@jax.jit
def _lscde_mean(m: LSCDEMapping, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    return jnp.vectorize(lambda xi: lscde_conditional_mean(m, xi), signature="(d)->(e),()")(x)


@jax.jit
def _lscde_density(m: LSCDEMapping, x: jax.Array, y: jax.Array) -> jax.Array:
    u = m.units
    log_jac = jnp.sum(jnp.log(u.y_scale))

    def one(xi, yi):
        logp = lscde.log_density(m.model, (xi - u.x_mean) / u.x_scale, (yi - u.y_mean) / u.y_scale)
        return jnp.exp(logp - log_jac)

    return jnp.vectorize(one, signature="(d),(e)->()")(x, y)


@functools.partial(jax.jit, static_argnames=("expectation",))
def _lscde_feature_expectation(m: LSCDEMapping, demos_x, feats: features.Features, gamma, expectation: str):
    return lscde_feature_expectation(feats.kind, feats.fmap, m, demos_x, gamma, expectation)
