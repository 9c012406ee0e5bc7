"""The stages of Algorithm 1 (paper sec. III), each written once for ONE repetition.

1. ``fit_mappings`` (line 3): the expert -> agent mappings of the raw paired samples, with the kernel centres
   and folds the stage chooses from a key: LSCDE with eq. 5's shared width (cross-validated), optionally
   refined to per-dimension widths, and the linear-regression baseline; ``fit_coupled_mappings``: the same LSCDE
   fit on the paired samples plus the weighted pairs of a coupling of unpaired samples (beyond the paper,
   docs/alignment.md);
2. ``method_feature_expectation`` (line 4): the demonstrations' feature expectation f_hat (eq. 7, generalised
   to psi) for one method of the tables (``METHODS``), from its mapping, or the agent-space baselines';
3. ``estimate_reward`` (line 5): REIRL on f_hat against the sampled trajectories' features, or
   ``estimate_reward_mce``: MCE IRL on f_hat against the learner's tabular model (docs/design.md 3.7);
4. forward RL and evaluation (line 6) are the domain's (``jaxal.domains.base.Domain.evaluate``).

The engine (``jaxal.engine.repetition``) batches these stages with ``jax.vmap`` over conditions,
methods, sweep points and repetitions; the public API (``jaxal.api``) composes the same functions for one problem.
Static sizes and traced values come grouped per stage (``lscde.LSCDEStatic`` / ``LSCDEHyper``,
``reirl.REIRLStatic`` / ``REIRLHyper``).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxal.core import coupling, defaults, features, lscde, mapping, mce, methods, reirl

METHODS = methods.NAMES


class Mappings(NamedTuple):
    """The mappings of one set of paired samples (Algorithm 1, line 3)."""

    shared: mapping.LSCDEMapping  # LSCDE with eq. 5's one width
    linear: mapping.LinearMapping | None  # least squares y = A x + b (sec. IV-C), when fitted
    per_dim: mapping.LSCDEMapping | None = None  # the per-dimension refinement of ``shared``, when fitted


class Baselines(NamedTuple):
    """The agent-space baselines' feature expectations [K] (None where the method is not run)."""

    optimal: jax.Array | None
    random: jax.Array | None


def fit_mappings(
    key: jax.Array,
    x: jax.Array,
    y: jax.Array,
    sample_weight: jax.Array | None,
    hyper: lscde.LSCDEHyper,
    static: lscde.LSCDEStatic,
    *,
    linear: bool = True,
    per_dim: bool = False,
    shuffle_folds: bool = False,
) -> Mappings:
    """Fit the mappings of paired samples x [n, dx], y [n, dy] (Algorithm 1, line 3; docs/design.md 3.1): the
    stage chooses its kernel centres from ``key`` and its folds (``lscde.fit_data``), then fits
    (``fit_prepared``).

    Args:
      key: PRNG key of the kernel centres (and of the fold permutation with ``shuffle_folds``).
      sample_weight: [n] 1 valid / 0 padding (a sweep's prefix of the samples), or None (all valid).
      hyper, static: the LSCDE fit's grids and static settings (``rules.split`` of an ``LSCDEConfig``; the
        stage sets ``fold_size``).
      linear, per_dim: static, as ``fit_prepared``; shuffle_folds: static, as ``lscde.fit_data``.
    Returns:
      ``Mappings``.
    """
    data, static = lscde.fit_data(key, x, y, sample_weight, static, shuffle_folds=shuffle_folds)
    return fit_prepared(data, hyper, static, linear=linear, per_dim=per_dim)


def fit_prepared(
    data: lscde.LSCDEData,
    hyper: lscde.LSCDEHyper,
    static: lscde.LSCDEStatic,
    *,
    linear: bool = True,
    per_dim: bool = False,
) -> Mappings:
    """``fit_mappings`` on samples whose folds and centres are already chosen (e.g. the coupling's pairs, which
    keep each pair's twin in its fold: ``jaxal.core.coupling.lscde_data``).

    The per-dimension search refines the shared fit of the same samples, folds and centres, so the shared and
    per-dimension mappings differ only in their widths.

    Args:
      data: the samples, their weights (1 valid / 0 padding), folds and kernel centres (``lscde.LSCDEData``).
      hyper, static: the LSCDE fit's grids and static settings.
      linear: static, also fit the linear-regression mapping; per_dim: static, also refine to per-dimension widths.
    Returns:
      ``Mappings``.
    """
    shared = mapping.fit_lscde_mapping(data, hyper, static)
    lin = mapping.fit_linear(data.x, data.y, data.sample_weight) if linear else None
    refined = mapping.refine_per_dim(shared, data, hyper, static) if per_dim else None
    return Mappings(shared, lin, refined)


def fit_coupled_mappings(
    key: jax.Array,
    x: jax.Array,
    y: jax.Array,
    pair_weight: jax.Array,
    x_u: jax.Array,
    y_u: jax.Array,
    a: jax.Array,
    b: jax.Array,
    hyper: lscde.LSCDEHyper,
    static: lscde.LSCDEStatic,
    coupling_hyper: coupling.CouplingHyper,
    coupling_static: coupling.CouplingStatic,
    *,
    top_k: int,
    shuffle_folds: bool = False,
) -> tuple[Mappings, coupling.Coupling]:
    """Line 3 of ``Proposed (OT)`` (docs/alignment.md, "From the plan to LSCDE's pairs"): the (fused) GW coupling
    of the unpaired samples with the paired ones as anchors (``couple_samples``), then the LSCDE mapping of the
    paired samples plus the coupling's pairs (``fit_on_coupling``). The public API's coupled fit is this function;
    the engine calls its two steps apart (its couplings run one sweep point after another).

    Args:
      key: PRNG key of the kernel centres, b = min(static.n_kernels, n + m_x top_k) drawn among all valid pairs
        (and, with ``shuffle_folds``, of the fold permutation).
      x, y: [n, dx], [n, dy] the paired samples (the anchors); pair_weight: [n] 1 valid / 0 padding.
      x_u, y_u: [m_x, dx], [m_y, dy] the unpaired samples; a, b: [m_x], [m_y] their weights (1 valid / 0 padding).
      hyper, static: the LSCDE fit's grids and static settings (``static.standardize`` also sets the coupling's
        units; its ``fold_size`` is not used: ``fit_on_coupling`` bounds the coupled folds itself);
        ``static.bandwidth == "per_dim"`` also refines the fit.
      coupling_hyper, coupling_static: the coupling's epsilon and anchor weight (traced), kind, caps, tolerances.
      top_k: static, pairs read off each row of the plan.
      shuffle_folds: static; see ``fit_on_coupling``.
    Returns:
      (``Mappings`` without the linear map, ``coupling.Coupling``: the plan and its convergence, which the caller
      must report: a coupling stopped on its cap is never silently used).
    """
    cp = couple_samples(x, y, pair_weight, x_u, y_u, a, b, coupling_hyper, coupling_static,
                        standardize=static.standardize)
    maps = fit_on_coupling(key, x, y, pair_weight, x_u, y_u, cp.plan, hyper, static, top_k=top_k,
                           shuffle_folds=shuffle_folds)
    return maps, cp


def couple_samples(x, y, pair_weight, x_u, y_u, a, b, coupling_hyper: coupling.CouplingHyper,
                   coupling_static: coupling.CouplingStatic, *, standardize: bool = False) -> coupling.Coupling:
    """The coupling step of ``fit_coupled_mappings``: ``coupling.couple`` of the unpaired samples with the paired
    ones as anchors, in the units LSCDE fits in: with ``standardize`` each dimension standardised over the
    unpaired samples (docs/alignment.md, "On the other domains": in raw units one wide dimension, such as the
    mountain car's position, would make every distance). The plan is the same either way in shape; the pairs
    read off it stay in raw units."""
    if not standardize:
        return coupling.couple(x_u, y_u, a, b, x, y, pair_weight, coupling_hyper, coupling_static)
    # Each space over its own unpaired samples and weights (their numbers may differ).
    (xm, xs), (ym, ys) = mapping.weighted_moments(x_u, a), mapping.weighted_moments(y_u, b)
    return coupling.couple((x_u - xm) / xs, (y_u - ym) / ys, a, b, (x - xm) / xs, (y - ym) / ys, pair_weight,
                           coupling_hyper, coupling_static)


def fit_on_coupling(key, x, y, pair_weight, x_u, y_u, plan, hyper: lscde.LSCDEHyper, static: lscde.LSCDEStatic,
                    *, top_k: int, shuffle_folds: bool = False) -> Mappings:
    """The fitting step of ``fit_coupled_mappings``: the ``top_k`` heaviest entries of each row of the coupling's
    ``plan`` [m_x, m_y] as weighted pairs (``coupling.top_k_pairs``) and the LSCDE mapping of the paired samples
    plus those pairs (``coupling.lscde_data``, ``fit_prepared``).

    shuffle_folds: static; False: the paired samples' folds by index and the coupled pairs' by their unpaired
    expert sample (the engine's); True: both permuted by ``fold_in(key, 1)``, still grouping each unpaired expert
    sample's pairs in one fold (for samples in an order, as ``lscde.fit_data``).
    """
    pairs = coupling.top_k_pairs(x_u, y_u, plan, top_k)
    n_kernels = min(static.n_kernels, x.shape[0] + pairs.x.shape[0])
    data = coupling.lscde_data(key, x, y, pair_weight, pairs, static.n_folds, n_kernels)
    if shuffle_folds:
        # Balanced random folds by a permutation of the paired samples and of the unpaired expert samples: a
        # coupled pair's fold still follows its unpaired sample, so no held-out x has a twin in its training folds.
        k_fold = jax.random.fold_in(key, 1)
        perm_c = jax.random.permutation(k_fold, x.shape[0])
        perm_u = jax.random.permutation(jax.random.fold_in(k_fold, 1), x_u.shape[0])
        order = jnp.concatenate([perm_c, perm_u[pairs.row]])
        data = data._replace(fold_ids=(order % static.n_folds).astype(jnp.int32))
    # Each fold holds at most ceil(n / F) paired samples and the top_k pairs of ceil(m_x / F) unpaired expert
    # samples (both by index mod F, or by a permutation's): held-out scores are computed on that many slots, not
    # on all n + m_x top_k pairs masked (measured: a third less time at 25 + 3 x 500 pairs).
    fold_size = -(-x.shape[0] // static.n_folds) + top_k * -(-x_u.shape[0] // static.n_folds)
    static = dataclasses.replace(static, fold_size=fold_size)
    return fit_prepared(data, hyper, static, linear=False, per_dim=static.bandwidth == "per_dim")


def proposed_mapping(mappings: Mappings, bandwidth: str) -> mapping.LSCDEMapping:
    """The LSCDE mapping of ``Proposed`` and ``Proposed (density)``: eq. 5's shared width, or per-dimension
    widths with ``bandwidth="per_dim"``."""
    if bandwidth not in defaults.BANDWIDTHS:
        raise ValueError(f"lscde.bandwidth={bandwidth!r} is not one of {defaults.BANDWIDTHS}")
    if bandwidth != "per_dim":
        return mappings.shared
    if mappings.per_dim is None:
        raise ValueError("lscde.bandwidth='per_dim' needs the per-dimension fit (fit_mappings(per_dim=True))")
    return mappings.per_dim


def demo_feature_expectation(
    fitted: mapping.LSCDEMapping | mapping.LinearMapping,
    feats: features.Features,
    x_demos: jax.Array,
    gamma: jax.Array,
    expectation: str = "mean",
) -> tuple[jax.Array, jax.Array]:
    """f_hat of the demonstrations x_demos [M, H, dx] through one mapping (eq. 7, generalised to psi).

    Returns:
      (f_hat [K], fallbacks [] int32: demonstration samples where LSCDE fell back to the nearest centre; 0 for
      the linear mapping, which maps every sample to psi(A x + b) whatever ``expectation`` says).
    """
    if isinstance(fitted, mapping.LinearMapping):
        f = mapping.linear_feature_expectation(feats.kind, feats.fmap, fitted, x_demos, gamma)
        return f, jnp.zeros((), jnp.int32)
    return mapping.lscde_feature_expectation(feats.kind, feats.fmap, fitted, x_demos, gamma, expectation)


def method_feature_expectation(
    method: str,
    mappings: Mappings,
    feats: features.Features,
    x_demos: jax.Array,
    gamma: jax.Array,
    baselines: Baselines,
    expectation: str = "mean",
    bandwidth: str = "shared",
) -> tuple[jax.Array, jax.Array]:
    """f_hat for one method of the tables (Algorithm 1, line 4; sec. IV-C): ``METHODS``, read from
    ``jaxal.core.methods.TABLE``.

    ``Proposed`` maps the demonstrations through ``proposed_mapping`` in the ``expectation`` mode,
    ``Proposed (density)`` through the same mapping in the density mode, ``Proposed (per-dim)`` through the
    per-dimension mapping, ``LinearRegression`` through the linear one; ``Optimal`` and ``Random`` are the
    agent-space demonstrations' own feature expectations (``baselines``).

    Returns:
      (f_hat [K], fallbacks [] int32), as ``demo_feature_expectation``.
    """
    if method not in methods.TABLE:
        raise ValueError(f"experiment.methods: {method!r} is not one of {METHODS}")
    row = methods.TABLE[method]
    if row.baseline is not None:
        f = getattr(baselines, row.baseline)
        if f is None:
            raise ValueError(f"the {method} baseline's feature expectation was not computed")
        return f, jnp.zeros((), jnp.int32)
    if row.mapping == "linear":
        if mappings.linear is None:
            raise ValueError(f"{method} needs the linear mapping (fit_mappings(linear=True))")
        return demo_feature_expectation(mappings.linear, feats, x_demos, gamma)
    fitted = proposed_mapping(mappings, row.bandwidth or bandwidth)
    return demo_feature_expectation(fitted, feats, x_demos, gamma, row.expectation or expectation)


def mean_features(F, n_features: int) -> jax.Array:
    """(1/M) sum_m F_m of trajectory features: a dense [M, K] matrix or implicit ``reirl.VisitCounts`` (the
    agent-space baselines' f_hat, sec. II)."""
    if isinstance(F, reirl.VisitCounts):
        return reirl.mean_counts(F, n_features)
    return jnp.mean(F, axis=0)


def estimate_reward(f_hat: jax.Array, F, hyper: reirl.REIRLHyper, static: reirl.REIRLStatic) -> reirl.REIRLResult:
    """R_hat = theta^T psi by REIRL on f_hat [K] against the sampled trajectories' features F (Algorithm 1, line 5;
    ``reirl.reirl``)."""
    return reirl.reirl(f_hat, F, hyper, static)


def estimate_reward_mce(f_hat: jax.Array, model: mce.TabularModel, gamma: jax.Array, hyper: mce.MCEHyper,
                        static: mce.MCEStatic) -> mce.MCEResult:
    """R_hat = theta^T psi by MCE IRL on f_hat [K] against the learner's tabular model (Algorithm 1, line 5 with
    the other estimator; ``mce.mce_irl``)."""
    return mce.mce_irl(f_hat, model, gamma, hyper, static)


def reward_diagnostics(res: reirl.REIRLResult | mce.MCEResult) -> dict:
    """A reward stage's record for the results, the same keys for both estimators (MCE has no line search: its
    ``reirl_ladder_chunks`` is 0; its stop reasons index ``reirl.STOP_REASONS`` too).

    ``reirl_scale_defined`` is 1 where the stage stopped on the gradient rule (a bounded dual's maximiser, whose
    theta has a scale) and 0 otherwise: an unbounded dual (the direction rule) has only a direction, and a run
    stopped by the cap has not shown which it is. ``reirl_theta_norm`` is |theta| as learned, a property of the
    problem only where the scale is defined (elsewhere it follows the stopping iteration)."""
    chunks = res.ladder_chunks if isinstance(res, reirl.REIRLResult) else jnp.zeros_like(res.grad_norm)
    return {
        "reirl_grad_norm": res.grad_norm,
        "reirl_theta_norm": jnp.linalg.norm(res.theta, axis=-1),
        "reirl_scale_defined": (res.stop_reason == reirl.STOP_GRADIENT).astype(jnp.int32),
        "reirl_nonfinite_steps": res.nonfinite_steps,
        "reirl_step": res.step,
        "reirl_ladder_chunks": chunks,
        "reirl_iters": res.n_iters,
        "reirl_stop_reason": res.stop_reason,
    }


def fit_diagnostics(mappings: Mappings, kernel_mask: jax.Array) -> dict:
    """The LSCDE fits' record for the results: chosen sigma and lambda, edges of the grids, kernels, empty fits."""
    shared = mappings.shared
    fit = {
        "sigma": shared.model.sigma,
        "lambda": shared.model.lam,
        "sigma_at_edge": shared.cv.sigma_at_edge,
        "lambda_at_edge": shared.cv.lambda_at_edge,
        "n_kernels": jnp.sum(kernel_mask).astype(jnp.int32),
        "all_alpha_zero": ~jnp.any(shared.model.alpha > 0),
        # The chosen model itself (the runner saves ``model_*`` entries to artifacts.npz, not to results.json):
        # centres and coefficients in standardised units, and the change of units that maps them back.
        "model_alpha": shared.model.alpha,
        "model_u": shared.model.u,
        "model_v": shared.model.v,
        "model_kernel_mask": shared.model.kernel_mask,
        "model_x_mean": shared.units.x_mean,
        "model_x_scale": shared.units.x_scale,
        "model_y_mean": shared.units.y_mean,
        "model_y_scale": shared.units.y_scale,
    }
    pd = mappings.per_dim
    if pd is not None and pd.per_dim is not None:
        fit.update(
            per_dim_sigma=pd.model.sigma,  # [dx + dy] expert dimensions first
            per_dim_scale=pd.per_dim.scales,
            per_dim_off=pd.per_dim.off,
            per_dim_lambda=pd.model.lam,
            per_dim_score=pd.per_dim.score,
            shared_score=pd.per_dim.shared_score,
            per_dim_steps=pd.per_dim.steps,
            per_dim_all_alpha_zero=~jnp.any(pd.model.alpha > 0),
            model_per_dim_alpha=pd.model.alpha,  # the same centres and units as the shared model
        )
    return fit
