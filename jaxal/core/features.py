"""Reward feature maps psi(y) in the agent space, and their expectation under a mapped demonstration.

The paper's reward is linear in features, R_hat(s) = theta^T psi(y(s)) (sec. II). With psi(y) = y a reward
can only peak at a border, yet the grid rewards of Fig. 2 peak at interior goals, so three maps are offered
(docs/design.md 3.2):

* ``onehot``   the indicator of the nearest agent state (``centres`` = the agent states' features);
* ``identity`` psi(y) = y;
* ``rbf``      Gaussian bumps exp(-|y - c|^2 / 2 s^2) on a lattice of ``centres`` with width ``width``.

The kind is a static Python string (it sets shapes); the map's arrays are a ``FeatureMap`` pytree. ``Features``
holds both (the kind as static pytree metadata), for the public API and the pipeline's stages.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxal.core import defaults

KINDS = defaults.FEATURE_KINDS


def as_float(a) -> jax.Array:
    """An array in the default float dtype (float32, or float64 under ``jax_enable_x64``)."""
    return jnp.asarray(a, dtype=jnp.result_type(float))


class FeatureMap(NamedTuple):
    """Arrays of a reward feature map psi (the kind is passed separately, as a static string)."""

    centres: jax.Array  # [K, dy] agent state features (onehot) or lattice centres (rbf); unused for identity
    width: jax.Array  # [] or [dy] rbf width s; unused otherwise


@functools.partial(jax.tree_util.register_dataclass, data_fields=["centres", "width"], meta_fields=["kind"])
@dataclass(frozen=True)
class Features:
    """Reward features psi(y) in the agent space; the reward is linear in them, R(s) = theta^T psi(y(s)).

    A pytree whose ``kind`` is static (it sets shapes), so it can be passed into jitted and vmapped functions
    (make one with ``jaxal.onehot_features``, ``rbf_features`` or ``identity_features``).

    Fields:
      kind: ``"onehot"`` (indicator of the nearest centre), ``"rbf"`` (Gaussian bumps) or ``"identity"``.
      centres: [K, dy] the centres (agent states' features for onehot, a lattice for rbf; [0, dy] for identity).
      width: [] or [dy] the rbf width s (unused otherwise).
    """

    kind: str
    centres: jax.Array  # [K, dy]
    width: jax.Array  # [] or [dy]

    @classmethod
    def of(cls, kind: str, fmap: FeatureMap) -> Features:
        """The ``Features`` of a (kind, ``FeatureMap``) pair (a ``Domain``'s ``feature_kind``, ``feature_map``)."""
        return cls(kind, fmap.centres, fmap.width)

    @property
    def n_features(self) -> int:
        """K, the number of reward features."""
        return n_features(self.kind, self.fmap, self.centres.shape[-1])

    @property
    def fmap(self) -> FeatureMap:
        """The ``FeatureMap`` (arrays only)."""
        return FeatureMap(self.centres, self.width)

    def psi(self, y: jax.Array) -> jax.Array:
        """psi(y): agent features y [..., dy] -> reward features [..., K]."""
        return jnp.vectorize(lambda yi: psi(self.kind, self.fmap, yi), signature="(d)->(k)")(as_float(y))


def n_features(kind: str, fmap: FeatureMap, dy: int) -> int:
    """Number K of reward features."""
    if kind == "identity":
        return dy
    return fmap.centres.shape[0]


def _sq_dist(y: jax.Array, centres: jax.Array) -> jax.Array:
    return jnp.sum((y[None, :] - centres) ** 2, axis=-1)


def psi(kind: str, fmap: FeatureMap, y: jax.Array) -> jax.Array:
    """Reward features psi(y) of one agent feature vector ``y`` [dy] -> [K]."""
    if kind == "identity":
        return y
    if kind == "onehot":
        nearest = jnp.argmin(_sq_dist(y, fmap.centres))
        return jax.nn.one_hot(nearest, fmap.centres.shape[0], dtype=y.dtype)
    if kind == "rbf":
        z = (y[None, :] - fmap.centres) / fmap.width
        return jnp.exp(-0.5 * jnp.sum(z**2, axis=-1))
    raise ValueError(f"features.kind={kind!r} is not one of {KINDS}")


def expected_psi_gaussian_mixture(
    kind: str, fmap: FeatureMap, weights: jax.Array, v: jax.Array, sigma: jax.Array
) -> jax.Array:
    """E[psi(y)] for y ~ sum_j w_j N(v_j, sigma^2 I), the LSCDE model p(y|x) (docs/design.md 3.2 ``density``).

    Args:
      weights: [b] mixture weights w_j(x) of eq. (7) (sum to 1; 0 on masked kernels).
      v: [b, dy] kernel centres in the agent space.
      sigma: [] or [dy] LSCDE kernel width in the agent space's units (per dimension after standardising).
    Returns:
      [K] expected features. For ``identity`` this is eq. (7) itself. For ``rbf`` the Gaussian-Gaussian closed
      form sum_j w_j (s^2/(s^2+sigma^2))^(dy/2) exp(-|v_j - c|^2 / 2(s^2+sigma^2)). For ``onehot`` the model
      density evaluated at each agent state, normalised over the finite set of states (no sampling anywhere).
    """
    dy = v.shape[-1]
    if kind == "identity":
        return weights @ v
    sigma2 = jnp.broadcast_to(jnp.asarray(sigma) ** 2, (dy,))
    if kind == "rbf":
        s2 = jnp.broadcast_to(fmap.width**2, (dy,))
        tot = s2 + sigma2
        scale = jnp.prod(jnp.sqrt(s2 / tot))
        d2 = jnp.sum((v[:, None, :] - fmap.centres[None, :, :]) ** 2 / tot, axis=-1)  # [b, K]
        return scale * (weights @ jnp.exp(-0.5 * d2))
    if kind == "onehot":
        # N(y_s; v_j, sigma) up to a constant shared by all states, which cancels in the normalisation. The
        # [b, S] kernel table does not depend on x, so under vmap over demonstration samples it is built
        # once and each sample costs one matrix-vector product. A sample whose mass underflows at every
        # state returns zeros; the caller (``mapping``) falls back and counts it.
        d2 = jnp.sum((v[:, None, :] - fmap.centres[None, :, :]) ** 2 / sigma2, axis=-1)  # [b, S]
        mass = weights @ jnp.exp(-0.5 * d2)
        total = jnp.sum(mass)
        return jnp.where(total > 0, mass / jnp.where(total > 0, total, 1.0), 0.0)
    raise ValueError(f"features.kind={kind!r} is not one of {KINDS}")


def discounted_sum(psi_traj: jax.Array, gamma: jax.Array) -> jax.Array:
    """Discounted feature counts sum_{t<H} gamma^t psi_t of one trajectory [H, K] -> [K] (sec. II, y^pi)."""
    horizon = psi_traj.shape[0]
    discount = gamma ** jnp.arange(horizon, dtype=psi_traj.dtype)
    return discount @ psi_traj


def feature_expectation(psi_demos: jax.Array, gamma: jax.Array) -> jax.Array:
    """Empirical feature expectation f_hat = (1/M) sum_m sum_{t<H} gamma^t psi(y_{m,t}) (sec. II, docs/design.md 3.2).

    Args:
      psi_demos: [M, H, K] reward features along M demonstrations of horizon H.
      gamma: [] discount rate.
    Returns:
      [K] discounted, NOT normalised, feature expectation.
    """
    horizon = psi_demos.shape[1]
    discount = gamma ** jnp.arange(horizon, dtype=psi_demos.dtype)
    return jnp.einsum("t,mtk->k", discount, psi_demos) / psi_demos.shape[0]
