"""A soft correspondence between unpaired expert and learner samples by optimal transport (docs/alignment.md).

Beyond the paper, which needs paired samples (sec. III-B): from n_c paired samples (the anchors, possibly none)
and unpaired samples X_u [m_x, dx] of the expert's and Y_u [m_y, dy] of the learner's feature space, find a
coupling P [m_x, m_y] (P >= 0, rows summing to a, columns to b) that solves the entropic fused Gromov-Wasserstein
problem

    min_P  sum_{i,k,j,l} (Cx_ik - Cy_jl)^2 P_ij P_kl  +  alpha sum_ij M_ij P_ij  -  epsilon H(P),

with Cx, Cy each space's own squared Euclidean distances divided by their mean (the spaces share no coordinates,
so only their internal geometry is compared, on one scale) and M the anchor term: each unpaired sample's
squared distances to the n_c anchors of its own space, divided by their mean in that space, compared across the
spaces, M_ij = mean_a (phi_x(x_i)_a - phi_y(y_j)_a)^2. Without anchors (or ``kind="gw"``) M is 0: plain GW, which
finds the correspondence only up to an isometry of the spaces; the anchors pin it down.

Everything here is for ONE instance; padded samples (weight 0) and padded anchors (mask 0) let sets of different
sizes share one shape, so a sweep over sample counts vmaps. ott-jax is imported inside ``couple``, so importing
jaxal does not load it.
"""

from __future__ import annotations

from typing import NamedTuple, cast

import jax
import jax.numpy as jnp

from jaxal.core import lscde
from jaxal.core.alignment_config import CouplingHyper, CouplingStatic
from jaxal.errors import ConfigError

KINDS = ("gw", "fgw")  # the problems solved (alignment.kind, besides none)
# fold_in tags of a repetition's unpaired expert and learner draws: keys of their own, so the repetition's five
# subkeys (``jaxal.core.keys.repetition_subkeys``), and every number that does not couple, stay as they were.
UNPAIRED_TAGS = (101, 102)


class Coupling(NamedTuple):
    """A coupling of the unpaired samples."""

    plan: jax.Array  # [m_x, m_y] transport plan, rows sum to a and columns to b (0 on padded samples)
    converged: jax.Array  # [] bool: the outer loop stopped on its tolerance and every inner solve converged
    n_iters: jax.Array  # [] int32 outer iterations run
    cost: jax.Array  # [] GW + alpha * anchor term at the normalised plan (no entropy), as ott reports it
    gw_cost: jax.Array  # [] the GW term alone at the normalised plan (``gw_objective``)


def check(x_u, y_u, x_c, y_c, hyper: CouplingHyper, static: CouplingStatic,
          count_key: str = "alignment.n_unpaired") -> None:
    """One-line ``ConfigError`` for settings the coupling cannot use, before any work: shapes always, epsilon
    and alpha where they are concrete (under jit the caller checks its config's values). ``count_key`` names what
    sets the number of unpaired samples (the command line's ``alignment.n_unpaired``; the API's ``unpaired``)."""
    if static.kind not in KINDS:
        raise ConfigError("alignment.kind", static.kind, " | ".join(KINDS))
    for key, value, allowed in (("alignment.epsilon", hyper.epsilon, "a number > 0"),
                                ("alignment.fused_penalty", hyper.fused_penalty, "a number >= 0")):
        if isinstance(value, jax.core.Tracer):
            continue
        v = float(value)
        if not (v > 0 if key.endswith("epsilon") else v >= 0) or v != v:
            raise ConfigError(key, v, allowed)
    for key, arr, ref, space in (("unpaired.x", x_u, x_c, "expert"), ("unpaired.y", y_u, y_c, "learner")):
        if jnp.ndim(arr) != 2 or jnp.shape(arr)[1] != jnp.shape(ref)[1]:
            raise ConfigError(key, f"shape {tuple(jnp.shape(arr))}",
                              f"[m, {jnp.shape(ref)[1]}]: {space} samples as wide as the paired ones")
    n_c, m = jnp.shape(x_c)[0], min(jnp.shape(x_u)[0], jnp.shape(y_u)[0])
    if n_c > m:
        raise ConfigError(count_key, m, f"at least the {n_c} paired samples (anchors) in each space")


def normalised_sq_dists(a: jax.Array, b: jax.Array, wa: jax.Array, wb: jax.Array) -> jax.Array:
    """|a_i - b_j|^2 / (its wa x wb weighted mean) [n, m]: one space's distances on a unit scale (1 if all 0)."""
    d = lscde._sq_dists(a, b)
    w = wa[:, None] * wb[None, :]
    mean = jnp.sum(w * d) / jnp.maximum(jnp.sum(w), 1e-30)
    return d / jnp.where(mean > 0, mean, 1.0)


def anchor_cost(x_u: jax.Array, y_u: jax.Array, a: jax.Array, b: jax.Array, x_c: jax.Array, y_c: jax.Array,
                anchor_mask: jax.Array) -> jax.Array:
    """The anchor term M [m_x, m_y]: mean over the anchors of the squared difference of the two samples'
    normalised distance profiles (0 without anchors)."""
    phi_x = normalised_sq_dists(x_u, x_c, a, anchor_mask) * anchor_mask  # [m_x, n_c]
    phi_y = normalised_sq_dists(y_u, y_c, b, anchor_mask) * anchor_mask  # [m_y, n_c]
    n_anchors = jnp.maximum(jnp.sum(anchor_mask), 1.0)
    # |p - q|^2 expanded: [m_x, m_y] without an [m_x, m_y, n_c] intermediate.
    sq = jnp.sum(phi_x**2, axis=1)[:, None] + jnp.sum(phi_y**2, axis=1)[None, :] - 2.0 * phi_x @ phi_y.T
    return jnp.maximum(sq, 0.0) / n_anchors


def gw_objective(cx: jax.Array, cy: jax.Array, plan: jax.Array) -> jax.Array:
    """sum_{ijkl} (cx_ik - cy_jl)^2 P_ij P_kl, expanded with the plan's marginals (Peyre et al. 2016, eq. 6)."""
    p, q = jnp.sum(plan, axis=1), jnp.sum(plan, axis=0)
    return p @ (cx**2) @ p + q @ (cy**2) @ q - 2.0 * jnp.sum((cx @ plan @ cy.T) * plan)


def couple(x_u: jax.Array, y_u: jax.Array, a: jax.Array, b: jax.Array, x_c: jax.Array, y_c: jax.Array,
           anchor_mask: jax.Array, hyper: CouplingHyper, static: CouplingStatic) -> Coupling:
    """The entropic (fused) GW coupling of unpaired samples (module doc; docs/alignment.md).

    Args:
      x_u: [m_x, dx] unpaired expert samples; a: [m_x] their weights (1 valid / 0 padding).
      y_u: [m_y, dy] unpaired learner samples; b: [m_y] their weights.
      x_c, y_c: [n_c, dx], [n_c, dy] the paired samples (anchors); anchor_mask: [n_c] 1 valid / 0 padding.
      hyper: epsilon and the anchor term's weight alpha (traced).
      static: the problem's kind and the solvers' iteration caps and tolerances.
    Returns:
      ``Coupling``, the plan normalised to the marginals a and b (each summing to their own total, scaled so
      that the plan sums to sum(a)).
    """
    from ott.geometry import geometry
    from ott.problems.quadratic import quadratic_problem
    from ott.solvers.linear import sinkhorn
    from ott.solvers.quadratic import gromov_wasserstein

    check(x_u, y_u, x_c, y_c, hyper, static)
    # An empty side (a sweep point without unpaired samples) is solved on uniform weights, so the solver sees
    # no 0/0, and its plan is zeroed: such a coupling contributes no mass.
    empty = (jnp.sum(a) <= 0) | (jnp.sum(b) <= 0)
    a_sum = jnp.where(empty, 0.0, jnp.sum(a))
    a_safe, b_safe = jnp.where(empty, 1.0, a), jnp.where(empty, 1.0, b)
    pa, pb = a_safe / jnp.sum(a_safe), b_safe / jnp.sum(b_safe)
    # An empty side's costs are 0 as well: the solver then stops after its minimum of iterations, so a batched
    # sweep's empty points do not hold the vmapped loop to a plain GW problem's iterations.
    cx = jnp.where(empty, 0.0, normalised_sq_dists(x_u, x_u, pa, pa))
    cy = jnp.where(empty, 0.0, normalised_sq_dists(y_u, y_u, pb, pb))
    m = jnp.where(empty, 0.0, anchor_cost(x_u, y_u, pa, pb, x_c, y_c, anchor_mask))
    alpha = hyper.fused_penalty if static.kind == "fgw" else jnp.zeros_like(hyper.fused_penalty)
    alpha = jnp.where(jnp.sum(anchor_mask) > 0, alpha, 0.0)
    prob = quadratic_problem.QuadraticProblem(
        geometry.Geometry(cost_matrix=cx), geometry.Geometry(cost_matrix=cy),
        geom_xy=geometry.Geometry(cost_matrix=m), fused_penalty=cast(float, alpha), a=pa, b=pb)
    inner = sinkhorn.Sinkhorn(threshold=static.sinkhorn_tol, max_iterations=static.sinkhorn_iters)
    solver = gromov_wasserstein.GromovWasserstein(
        # epsilon and alpha stay traced (ott only multiplies by them), so changing them does not recompile.
        inner, epsilon=cast(float, hyper.epsilon), threshold=static.tol, min_iterations=static.min_iters,
        max_iterations=static.n_iters, warm_start=True)
    out = solver(prob)
    plan = out.matrix
    cost = jnp.asarray(out.primal_cost)
    # ott stops the outer loop on a non-finite cost as on convergence: only a finite plan has converged.
    finite = jnp.all(jnp.isfinite(plan)) & jnp.isfinite(cost)
    return Coupling(
        plan=jnp.where(empty, 0.0, plan * a_sum),
        converged=jnp.asarray(out.converged, bool) & finite,
        n_iters=jnp.sum(out.costs != -1).astype(jnp.int32),
        cost=cost,
        gw_cost=gw_objective(cx, cy, plan),
    )


class CoupledPairs(NamedTuple):
    """Weighted pairs read off a coupling, for LSCDE's weighted fit (``lscde.LSCDEData``)."""

    x: jax.Array  # [n, dx] expert samples
    y: jax.Array  # [n, dy] their learner counterparts
    weight: jax.Array  # [n] sample weights (each unpaired expert sample carries its own weight a_i in all)
    row: jax.Array  # [n] int the unpaired expert sample each pair comes from (folds must group by it)


def top_k_pairs(x_u: jax.Array, y_u: jax.Array, plan: jax.Array, k: int) -> CoupledPairs:
    """The k heaviest entries of each row of the plan as pairs (x_i, y_j), weighted by P_ij renormalised so each
    row's kept mass is its own marginal a_i (k = 1: the hard assignment of each x_i) -> n = m_x k pairs."""
    mass, idx = jax.lax.top_k(plan, k)  # [m_x, k]
    row_mass = jnp.sum(plan, axis=1, keepdims=True)
    kept = jnp.sum(mass, axis=1, keepdims=True)
    w = jnp.where(kept > 0, mass * row_mass / jnp.where(kept > 0, kept, 1.0), 0.0)
    m_x = x_u.shape[0]
    rows = jnp.repeat(jnp.arange(m_x, dtype=jnp.int32), k)
    return CoupledPairs(x_u[rows], y_u[idx.reshape(-1)], w.reshape(-1), rows)


def barycentric_pairs(x_u: jax.Array, y_u: jax.Array, plan: jax.Array) -> CoupledPairs:
    """One pair (x_i, y_bar_i) per unpaired expert sample, y_bar_i = sum_j P_ij y_j / sum_j P_ij, weighted by the
    row's mass (0 for padded rows)."""
    row_mass = jnp.sum(plan, axis=1)
    y_bar = plan @ y_u / jnp.where(row_mass > 0, row_mass, 1.0)[:, None]
    return CoupledPairs(x_u, y_bar, row_mass, jnp.arange(x_u.shape[0], dtype=jnp.int32))


def lscde_data(key: jax.Array, x_c: jax.Array, y_c: jax.Array, pair_weight: jax.Array, pairs: CoupledPairs,
               n_folds: int, n_kernels: int) -> lscde.LSCDEData:
    """LSCDE's data from the real pairs (weight 1 valid / 0 padding, folds by index as in Table III's sweep) and
    the coupled pairs (their own weights, folds by the unpaired expert sample they come from, so no held-out x has
    a twin in its training folds); ``n_kernels`` centres drawn among all valid pairs (``lscde.choose_centres``).

    Returns:
      ``lscde.LSCDEData`` of n_c + n pairs, the real ones first.
    """
    n_c = x_c.shape[0]
    x = jnp.concatenate([x_c, pairs.x.astype(x_c.dtype)])
    y = jnp.concatenate([y_c, pairs.y.astype(y_c.dtype)])
    weight = jnp.concatenate([pair_weight, pairs.weight.astype(pair_weight.dtype)])
    folds = (jnp.concatenate([jnp.arange(n_c, dtype=jnp.int32), pairs.row]) % n_folds).astype(jnp.int32)
    centre_idx, kernel_mask = lscde.choose_centres(key, (weight > 0).astype(weight.dtype), n_kernels)
    return lscde.LSCDEData(x, y, weight, folds, centre_idx, kernel_mask)
