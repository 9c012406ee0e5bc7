"""Least-Squares Conditional Density Estimation (Sugiyama et al. 2010; paper eq. 3-5, 7; docs/design.md 3.1).

p(y|x) is modelled as alpha^T phi(x, y) / Z(x) with Gaussian product kernels (eq. 5)

    phi_l(x, y) = exp(-|x - u_l|^2 / 2 sigma^2) exp(-|y - v_l|^2 / 2 sigma^2),

one width sigma for x and y. Everything here works for ONE data set; padded samples (weight 0) and padded
kernels (mask 0) let sets of different sizes share one shape, so a sweep over sample counts vmaps.

Beyond eq. 5, ``sigma`` may also be a vector [dx + dy] of per-dimension widths (expert dimensions first),

    phi_l(x, y) = exp(-sum_d (x_d - u_ld)^2 / 2 sigma_d^2) exp(-sum_e (y_e - v_le)^2 / 2 sigma_{dx+e}^2),

chosen by ``refine_per_dim``: a compass search on the log-widths and log-lambda of the same cross-validation
score, from the shared optimum. A scalar ``sigma`` is computed exactly as before (eq. 5 bit for bit).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxal.core import defaults
from jaxal.core.lscde_config import LSCDEConfig, LSCDEHyper, LSCDEStatic, fold_size  # noqa: F401

# The reference code's density floor (MATLAB eps), a fixed constant so float32 and float64 choose alike.
DENSITY_FLOOR = 2.2e-16
SCORES = defaults.LSCDE_SCORES
BANDWIDTHS = defaults.BANDWIDTHS
# Per-dimension widths s_d sigma* are kept in the range allowed for sigma itself (docs/reference.md, "Bad input":
# beyond it the kernels are all 0 or all 1 in float32), so a sigma grid at its edges works with any scale range.
WIDTH_RANGE = defaults.SIGMA_RANGE
# A per-dimension width at least this many standard deviations of the samples on its dimension is "off": between two
# samples 12 sd apart its kernel factor is still exp(-12^2 / (2 100^2)) = 0.993.
OFF_SPREADS = defaults.OFF_SPREADS
PER_DIM_MIN_DECREASE = defaults.PER_DIM_MIN_DECREASE


class LSCDEData(NamedTuple):
    """The paired samples of one fit, with their cross-validation folds and kernel centres (padded samples have
    weight 0 and padded kernels mask 0, so sets of different sizes share one shape)."""

    x: jax.Array  # [n, dx] expert features x^c_i
    y: jax.Array  # [n, dy] agent features y^c_i
    sample_weight: jax.Array  # [n] 1 valid / 0 padding
    fold_ids: jax.Array  # [n] int fold of each sample (only valid samples are ever used)
    centre_idx: jax.Array  # [b] int indices of the kernel centres among the samples (``choose_centres``)
    kernel_mask: jax.Array  # [b] 1 real kernel / 0 padding


class LSCDEModel(NamedTuple):
    """A fitted LSCDE model."""

    alpha: jax.Array  # [b] non-negative coefficients, 0 on masked kernels
    u: jax.Array  # [b, dx] kernel centres in the expert space
    v: jax.Array  # [b, dy] kernel centres in the agent space
    kernel_mask: jax.Array  # [b] 1.0 for real kernels, 0.0 for padding
    sigma: jax.Array  # [] Gaussian width (eq. 5), or [dx + dy] per-dimension widths (expert dimensions first)
    lam: jax.Array  # [] ridge regulariser lambda


class CVResult(NamedTuple):
    """Cross-validation outcome over the sigma x lambda grid."""

    scores: jax.Array  # [n_sigma, n_lambda] held-out score (lower is better), mean over folds
    sigma_index: jax.Array  # [] int32
    lambda_index: jax.Array  # [] int32
    sigma_at_edge: jax.Array  # [] bool: the chosen sigma is the first or last of its grid
    lambda_at_edge: jax.Array  # [] bool


class PerDimResult(NamedTuple):
    """Outcome of the per-dimension width search (``refine_per_dim``), started from the shared optimum."""

    scales: jax.Array  # [dx + dy] chosen multiples of the shared sigma (1 where the shared width was kept)
    # [dx + dy] bool: the width is at least OFF_SPREADS times the samples' sd on that dimension (switched off)
    off: jax.Array
    score: jax.Array  # [] held-out score at the chosen widths and lambda (never above the shared optimum's)
    shared_score: jax.Array  # [] the shared optimum's held-out score (the start)
    steps: jax.Array  # [] int32 coordinate visits (one scored point each; at most per_dim_passes x (dx + dy + 1))


def split_widths(sigma: jax.Array, dx: int) -> tuple[jax.Array, jax.Array]:
    """(expert widths, agent widths): ``sigma`` itself twice when shared ([]), else its two parts [dx], [dy]."""
    sigma = jnp.asarray(sigma)
    if sigma.ndim == 0:
        return sigma, sigma
    return sigma[:dx], sigma[dx:]


def agent_widths(model: LSCDEModel) -> jax.Array:
    """The agent-space kernel width(s) of a model: [] shared, or [dy] per dimension."""
    return split_widths(model.sigma, model.u.shape[-1])[1]


def _log_kernel(a: jax.Array, b: jax.Array, width: jax.Array, factor: float) -> jax.Array:
    """-sum_d (a_id - b_jd)^2 / (factor width_d^2) [n, m]; a shared width keeps eq. 5's exact operations."""
    if width.ndim == 0:
        return -_sq_dists(a, b) / (factor * width**2)
    # Per dimension: distances between coordinates divided by their widths. (The literal sum of
    # (a - b)^2 / (factor width^2) is miscompiled by XLA:CPU under jit + vmap over widths in jax 0.10.2: rows of
    # the batch came out wrong by up to 1e4; this form is computed correctly, checked against eager mode.)
    return -_sq_dists(a / width, b / width) / factor


def _log_gauss_norm(width: jax.Array, dy: int, scale: float | jax.Array) -> jax.Array:
    """log prod_e (scale width_e): dy log(scale sigma) shared, the sum of the logs per dimension."""
    if width.ndim == 0:
        return dy * jnp.log(scale * width)
    return jnp.sum(jnp.log(scale * width))


def _sq_dists(a: jax.Array, b: jax.Array) -> jax.Array:
    """|a_i - b_j|^2 [n, m], computed by differences (not the expanded form) so it is never negative."""
    return jnp.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=-1)


def choose_centres(key: jax.Array, sample_weight: jax.Array, n_kernels: int) -> tuple[jax.Array, jax.Array]:
    """b = min(n_kernels, n_valid) centres drawn uniformly without replacement among the valid samples.

    Args:
      key: PRNG key.
      sample_weight: [n] 1 for valid samples, 0 for padding.
      n_kernels: static maximum number of kernels (the padded kernel count).
    Returns:
      (centre_idx [n_kernels] int32, kernel_mask [n_kernels] float). Padded kernels point at a valid sample
      but are masked out.
    """
    n = sample_weight.shape[0]
    priority = jax.random.uniform(key, (n,), jnp.float32)  # float32 draws: the same centres under x64
    priority = jnp.where(sample_weight > 0, priority, 2.0)  # valid samples first, in random order
    order = jnp.argsort(priority)
    n_valid = jnp.sum(sample_weight > 0)
    if n_kernels > n:
        order = jnp.concatenate([order, jnp.zeros((n_kernels - n,), order.dtype)])
    slots = jnp.arange(n_kernels)
    kernel_mask = (slots < n_valid).astype(sample_weight.dtype)
    centre_idx = jnp.where(slots < n_valid, order[:n_kernels], order[0]).astype(jnp.int32)
    return centre_idx, kernel_mask


def fit_data(
    key: jax.Array,
    x: jax.Array,
    y: jax.Array,
    sample_weight: jax.Array | None,
    static: LSCDEStatic,
    *,
    shuffle_folds: bool = False,
) -> tuple[LSCDEData, LSCDEStatic]:
    """The one fit's ``LSCDEData`` and its ``static`` from the raw paired samples x [n, dx], y [n, dy]: the
    stage's entry (Algorithm 1, line 3), so the engine, the API and the bench prepare a fit alike.

    b = min(static.n_kernels, n) centres are drawn with ``key`` among the valid samples (``choose_centres``).
    Folds are by index, i mod n_folds: the paired samples are i.i.d., so these are random folds, and a prefix of
    the samples keeps its folds (a sweep over sample counts nests its folds like its samples). With
    ``shuffle_folds`` the same balanced folds are permuted by ``fold_in(key, 1)``, for samples in an order (e.g.
    along trajectories). Either way a fold holds at most ceil(n / n_folds) samples, the returned static's
    ``fold_size``.

    Args:
      key: PRNG key of the centres (and of the fold permutation).
      sample_weight: [n] 1 valid / 0 padding, or None (all valid).
      static: the fit's static settings (``rules.static_part(LSCDEConfig)``); its ``fold_size`` is set here.
      shuffle_folds: static.
    Returns:
      (``LSCDEData``, ``static`` with ``fold_size``).
    """
    n = x.shape[0]
    static = dataclasses.replace(static, fold_size=fold_size(n, static.n_folds))
    weight = jnp.ones((n,), x.dtype) if sample_weight is None else sample_weight
    centre_idx, kernel_mask = choose_centres(key, weight, min(static.n_kernels, n))
    fold_ids = jnp.arange(n) % static.n_folds
    if shuffle_folds:
        fold_ids = fold_ids[jax.random.permutation(jax.random.fold_in(key, 1), n)]
    return LSCDEData(x, y, weight, fold_ids, centre_idx, kernel_mask), static


def design_matrices(
    x: jax.Array,
    y: jax.Array,
    sample_weight: jax.Array,
    u: jax.Array,
    v: jax.Array,
    kernel_mask: jax.Array,
    sigma: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """H and h of the LSCDE least-squares problem (Sugiyama et al. 2010, eq. 9-10; docs/design.md 3.1).

    H_ll' = (sqrt(pi) sigma)^dy exp(-|v_l - v_l'|^2 / 4 sigma^2) mean_i k(x_i,u_l) k(x_i,u_l'),
    h_l = mean_i phi_l(x_i, y_i); means weighted by ``sample_weight``; padded kernels get zero rows.
    Per-dimension widths ``sigma`` [dx + dy]: prod_e sqrt(pi) sigma_e and each dimension's own width in the
    exponents (the y-integral of two Gaussians factorises over dimensions).

    Returns:
      (H [b, b], h [b]).
    """
    dy = y.shape[-1]
    sx, sy = split_widths(sigma, x.shape[-1])
    wsum = jnp.maximum(jnp.sum(sample_weight), 1.0)
    kx = jnp.exp(_log_kernel(x, u, sx, 2.0)) * kernel_mask  # [n, b]
    ky = jnp.exp(_log_kernel(y, v, sy, 2.0))  # [n, b]
    kvv = jnp.exp(_log_kernel(v, v, sy, 4.0))  # [b, b]
    weighted = kx * sample_weight[:, None]
    if sy.ndim == 0:
        norm = (jnp.sqrt(jnp.pi) * sigma) ** dy
    else:
        norm = jnp.prod(jnp.sqrt(jnp.pi) * sy)
    H = norm * kvv * (weighted.T @ kx) / wsum
    h = jnp.sum(weighted * ky, axis=0) / wsum
    return H, h


def _masked_system(H: jax.Array, kernel_mask: jax.Array) -> jax.Array:
    # Padded kernels become an identity block with zero right-hand side, so their alpha is exactly 0 and the
    # real block is solved as if the padding were not there.
    outer = kernel_mask[:, None] * kernel_mask[None, :]
    return H * outer + jnp.diag(1.0 - kernel_mask)


def _alpha_from_system(Hm, h, lam, kernel_mask):
    # H is a Schur product of Gram matrices (positive semi-definite), so H + lambda I is positive definite and
    # a Cholesky factorisation per lambda is the cheap exact solve: on CPU one 100 x 100 eigendecomposition
    # costs about as much as 25 Cholesky factorisations, so nine lambdas are cheaper this way (measured).
    eye = jnp.eye(Hm.shape[0], dtype=Hm.dtype)
    factor = jax.scipy.linalg.cho_factor(Hm + lam * eye, lower=True)
    alpha = jax.scipy.linalg.cho_solve(factor, h * kernel_mask)
    # Where float rounding leaves H + lambda I numerically indefinite (a wide sigma with a tiny lambda) the
    # factorisation fails with NaNs: that candidate becomes an empty model, whose CV score is the worst.
    alpha = jnp.where(jnp.all(jnp.isfinite(alpha)), alpha, 0.0)
    return jnp.maximum(alpha, 0.0) * kernel_mask


def solve_alpha(H: jax.Array, h: jax.Array, lam: jax.Array, kernel_mask: jax.Array) -> jax.Array:
    """alpha = max(0, (H + lambda I)^-1 h) on the real kernels, 0 on padding (Sugiyama et al. 2010, eq. 11)."""
    return _alpha_from_system(_masked_system(H, kernel_mask), h, lam, kernel_mask)


def fit(
    x: jax.Array,
    y: jax.Array,
    sample_weight: jax.Array,
    u: jax.Array,
    v: jax.Array,
    kernel_mask: jax.Array,
    sigma: jax.Array,
    lam: jax.Array,
) -> LSCDEModel:
    """Fit alpha for fixed (sigma, lambda) on weighted samples x [n, dx], y [n, dy] (eq. 4-5; ``sigma`` [] or
    [dx + dy])."""
    H, h = design_matrices(x, y, sample_weight, u, v, kernel_mask, sigma)
    alpha = solve_alpha(H, h, lam, kernel_mask)
    return LSCDEModel(alpha, u, v, kernel_mask, jnp.asarray(sigma), jnp.asarray(lam))


def _log_alpha(model: LSCDEModel) -> jax.Array:
    return jnp.where(model.alpha > 0, jnp.log(jnp.where(model.alpha > 0, model.alpha, 1.0)), -jnp.inf)


def log_density(model: LSCDEModel, x: jax.Array, y: jax.Array) -> jax.Array:
    """log p(y|x) = log alpha^T phi(x, y) - log Z(x), Z(x) = (sqrt(2 pi) sigma)^dy sum_l alpha_l k(x, u_l).

    Computed in log space; -inf where the model puts no mass near x (all alpha_l k(x, u_l) = 0). Per-dimension
    widths: (sqrt(2 pi) sigma)^dy becomes prod_e sqrt(2 pi) sigma_e.
    """
    dy = y.shape[-1]
    sx, sy = split_widths(model.sigma, x.shape[-1])
    log_a = _log_alpha(model)
    if sx.ndim == 0:
        log_kx = -jnp.sum((x - model.u) ** 2, axis=-1) / (2.0 * model.sigma**2)
        log_ky = -jnp.sum((y - model.v) ** 2, axis=-1) / (2.0 * model.sigma**2)
    else:
        log_kx = _log_kernel(x[None], model.u, sx, 2.0)[0]
        log_ky = _log_kernel(y[None], model.v, sy, 2.0)[0]
    log_num = jax.nn.logsumexp(log_a + log_kx + log_ky)
    log_z = _log_gauss_norm(sy, dy, jnp.sqrt(2.0 * jnp.pi)) + jax.nn.logsumexp(log_a + log_kx)
    return jnp.where(jnp.isfinite(log_z), log_num - log_z, -jnp.inf)


def density(model: LSCDEModel, x: jax.Array, y: jax.Array) -> jax.Array:
    """p(y|x) of eq. (6)'s integrand, normalised over y (0 where the model is empty near x)."""
    return jnp.exp(log_density(model, x, y))


def mixture_weights(model: LSCDEModel, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Eq. (7)'s soft-max weights w_j(x) = alpha_j k(x, u_j) / sum_k alpha_k k(x, u_k), in log space.

    Where every alpha_j k(x, u_j) is 0 (all alpha 0), fall back to the nearest real centre (docs/design.md 3.1); with
    per-dimension widths "nearest" is measured in those widths (a switched-off dimension hardly counts).

    Returns:
      (w [b] summing to 1, fallback [] bool).
    """
    sx = split_widths(model.sigma, x.shape[-1])[0]
    if sx.ndim == 0:
        d2 = jnp.sum((x - model.u) ** 2, axis=-1)
        logits = _log_alpha(model) - d2 / (2.0 * model.sigma**2)
    else:
        d2 = -_log_kernel(x[None], model.u, sx, 1.0)[0]
        logits = _log_alpha(model) - d2 / 2.0
    fallback = ~jnp.isfinite(jax.nn.logsumexp(logits))
    nearest = jnp.argmin(jnp.where(model.kernel_mask > 0, d2, jnp.inf))
    w_nearest = jax.nn.one_hot(nearest, d2.shape[0], dtype=d2.dtype)
    safe_logits = jnp.where(fallback, 0.0, logits)
    w = jnp.where(fallback, w_nearest, jax.nn.softmax(safe_logits))
    return w, fallback


def conditional_mean(model: LSCDEModel, x: jax.Array) -> jax.Array:
    """m(x) = E[y|x] = sum_j w_j(x) v_j (eq. 7 before averaging over the demonstration samples) -> [dy]."""
    w, _ = mixture_weights(model, x)
    return w @ model.v


def _fold_score(model: LSCDEModel, x, y, heldout_weight, score: str):
    if score == "nll":
        logp = jax.vmap(lambda xi, yi: log_density(model, xi, yi))(x, y)
        logp = jnp.maximum(logp, jnp.log(DENSITY_FLOOR))
        return -jnp.sum(heldout_weight * logp) / jnp.maximum(jnp.sum(heldout_weight), 1.0)
    # Squared-loss criterion of Sugiyama et al. (2010), eq. 16: 1/2 alpha^T H_te alpha - h_te^T alpha.
    H, h = design_matrices(x, y, heldout_weight, model.u, model.v, model.kernel_mask, model.sigma)
    return 0.5 * model.alpha @ H @ model.alpha - h @ model.alpha


class _CVData(NamedTuple):
    """What every held-out score of one cross-validation shares (samples, folds, centres)."""

    x: jax.Array
    y: jax.Array
    sample_weight: jax.Array
    fold_ids: jax.Array
    centre_idx: jax.Array
    kernel_mask: jax.Array
    static: LSCDEStatic


def _fold_scores(d: _CVData, sigma: jax.Array, lambda_grid: jax.Array) -> jax.Array:
    """Held-out scores [n_folds, n_lambda] of widths ``sigma`` ([] or [dx + dy]), per fold and lambda.

    H and h are built once per fold and solved by one Cholesky factorisation per lambda.
    """
    u, v = d.x[d.centre_idx], d.y[d.centre_idx]
    st = d.static

    def per_fold(fold):
        in_fold = d.fold_ids == fold
        train_w = d.sample_weight * (~in_fold)
        test_w = d.sample_weight * in_fold
        kmask = d.kernel_mask
        if st.mask_heldout_centres:
            kmask = kmask * (~in_fold[d.centre_idx])
        H, h = design_matrices(d.x, d.y, train_w, u, v, kmask, sigma)
        Hm = _masked_system(H, kmask)
        if st.fold_size is None:
            x_te, y_te, w_te = d.x, d.y, test_w
        else:
            idx = jnp.nonzero(in_fold, size=st.fold_size, fill_value=0)[0]
            w_te = jnp.where(jnp.arange(st.fold_size) < jnp.sum(in_fold), test_w[idx], 0.0)
            x_te, y_te = d.x[idx], d.y[idx]

        def per_lambda(lam):
            alpha = _alpha_from_system(Hm, h, lam, kmask)
            model = LSCDEModel(alpha, u, v, kmask, sigma, lam)
            return _fold_score(model, x_te, y_te, w_te, st.score)

        return jax.vmap(per_lambda)(lambda_grid)

    return jax.vmap(per_fold)(jnp.arange(st.n_folds))


def _grid_scores(d: _CVData, widths: jax.Array, lambda_grid: jax.Array) -> jax.Array:
    """Held-out score [n_cand, n_lambda] of each candidate width(s) ``widths`` [n_cand, ...], mean over folds."""
    per_fold = jax.vmap(lambda s: _fold_scores(d, s, lambda_grid))(widths)  # [n_cand, n_folds, n_lambda]
    return jnp.mean(per_fold, axis=1)


def cross_validate(data: LSCDEData, hyper: LSCDEHyper, static: LSCDEStatic) -> tuple[LSCDEModel, CVResult]:
    """K-fold cross-validation of (sigma, lambda), then a refit on all samples (paper sec. IV-A; docs/design.md 3.1).

    The folds x sigma x lambda grid is one vmapped computation: H and h are built once per (sigma, fold) and
    solved by one Cholesky factorisation per lambda. Centres are fixed across folds (drawn once from all
    samples, as the reference code does); ``static.mask_heldout_centres`` drops, in each fold, the kernels whose
    centre is held out.

    Args:
      data: the paired samples x [n, dx], y [n, dy], their weights, folds and kernel centres (``LSCDEData``).
      hyper: the candidate grids ``sigma_grid`` [n_sigma] and ``lambda_grid`` [n_lambda] (traced: no recompile).
      static: folds, fold size, held-out score and centre masking (``LSCDEStatic``; ``standardize`` and
        the ``per_dim_*`` settings are not read here).
    Returns:
      (model refitted on all samples at the chosen (sigma, lambda), CVResult).
    """
    _check_score(static)
    sigma_grid, lambda_grid = hyper.sigma_grid, hyper.lambda_grid
    x, y, sample_weight, fold_ids, centre_idx, kernel_mask = data
    d = _CVData(*data, static)
    scores = _grid_scores(d, sigma_grid, lambda_grid)  # [n_sigma, n_lambda]
    flat = jnp.argmin(scores)
    si, li = jnp.divmod(flat, scores.shape[1])
    sigma, lam = sigma_grid[si], lambda_grid[li]
    model = fit(x, y, sample_weight, x[centre_idx], y[centre_idx], kernel_mask, sigma, lam)
    cv = CVResult(
        scores=scores,
        sigma_index=si.astype(jnp.int32),
        lambda_index=li.astype(jnp.int32),
        sigma_at_edge=(si == 0) | (si == sigma_grid.shape[0] - 1),
        lambda_at_edge=(li == 0) | (li == lambda_grid.shape[0] - 1),
    )
    return model, cv


def _check_score(static: LSCDEStatic) -> None:
    if static.score not in SCORES:
        raise ValueError(f"lscde.score={static.score!r} is not one of {SCORES}")


def _widths(sigma0: jax.Array, scales: jax.Array) -> jax.Array:
    return jnp.clip(sigma0 * scales, *WIDTH_RANGE)


def _cv_scores(d: _CVData, widths: jax.Array, lambdas: jax.Array) -> jax.Array:
    """The cross-validation score of one width vector ``widths`` [dx + dy] at each lambda of ``lambdas``
    [n_lambda]: the mean over the folds of ``_fold_scores``, the shared CV's own scorer -> [n_lambda]."""
    return jnp.mean(_fold_scores(d, widths, lambdas), axis=0)


def weighted_moments(a: jax.Array, weight: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Each column's mean and variance [d] over the samples ``a`` [n, d], weighted by ``weight`` [n] (1 valid,
    0 padding)."""
    wsum = jnp.maximum(jnp.sum(weight), 1.0)
    mean = weight @ a / wsum
    return mean, weight @ (a - mean) ** 2 / wsum


def _min_decrease(best: jax.Array) -> jax.Array:
    """The least decrease of the CV score that counts as one (``PER_DIM_MIN_DECREASE``, relative above 1)."""
    return PER_DIM_MIN_DECREASE * jnp.maximum(1.0, jnp.abs(best))


def refine_per_dim(
    data: LSCDEData, cv: CVResult, hyper: LSCDEHyper, static: LSCDEStatic
) -> tuple[LSCDEModel, PerDimResult]:
    """Per-dimension widths sigma_d = s_d sigma* and lambda by a compass search on the cross-validation score.

    Beyond eq. 5 (which has one sigma). The objective is the shared CV's: the mean over the same folds of the same
    held-out score (``cross_validate``), here a function of theta = (log s_1 .. log s_{dx+dy}, log lambda). From the
    shared optimum (s = 1, lambda*), ``static.per_dim_passes`` passes visit the dx + dy + 1 coordinates of theta in
    turn, and each visit scores one point with the shared CV's own scorer (``_fold_scores``): theta + d_c h_c e_c, a
    step h_c along the coordinate's current direction d_c (at first +1: wider, a larger lambda; the other one where
    a bound leaves no room). The point replaces theta only if it lowers the best score so far by at least
    ``PER_DIM_MIN_DECREASE`` x max(1, |best|) (so that on a flat score rounding does not decide); then h_c doubles
    (a move that worked is tried further next time). Otherwise d_c reverses, and after two failures in a row (both
    directions) h_c halves (the optimum along c is closer than h_c). Every h_c starts at ``per_dim_step`` decades; a
    coordinate whose step fell below ``per_dim_tol`` decades is not tried again, and the search ends when none is
    left. The scales stay within ``per_dim_scale_range`` (and the widths within ``WIDTH_RANGE``), lambda within
    ``lambda_grid``'s range. A last pass scores the whole lambda grid at the chosen widths (a grid value is taken
    where it scores lower by the same margin). So the result is never worse in CV than the shared optimum, and a
    step costs one width vector at one lambda (the coordinate grid this replaces: seven width vectors at nine
    lambdas).

    A dimension whose width ends at least ``OFF_SPREADS`` times the data's standard deviation on it is reported
    ``off``: its kernel factor is nearly constant over the data, so it hardly affects eq. 5 and eq. 7.

    The search is one ``lax.while_loop`` (under vmap it runs until every instance has stopped, the stopped ones
    frozen), so it stays jitted and vmaps over repetitions and sweeps.

    Args:
      cv: the shared cross-validation of the same data (``cross_validate`` with the same folds and centres).
      hyper: the grids ``cv`` was computed on.
      static: as in ``cross_validate``; ``per_dim_passes``, ``per_dim_step``, ``per_dim_tol`` and
        ``per_dim_scale_range`` set the search.
      Other arguments as in ``cross_validate``.
    Returns:
      (model refitted on all samples at the chosen widths [dx + dy] and lambda, PerDimResult).
    """
    _check_score(static)
    sigma_grid, lambda_grid = hyper.sigma_grid, hyper.lambda_grid
    x, y, sample_weight, fold_ids, centre_idx, kernel_mask = data
    d = _CVData(*data, static)
    n_dims = x.shape[-1] + y.shape[-1]
    n_coords = n_dims + 1
    sigma0 = sigma_grid[cv.sigma_index]
    shared_score = cv.scores[cv.sigma_index, cv.lambda_index]
    dtype = sigma0.dtype
    ln10 = jnp.log(jnp.asarray(10.0, dtype))
    log_lo, log_hi = (jnp.log(jnp.asarray(v, dtype)) for v in static.per_dim_scale_range)
    lo = jnp.concatenate([jnp.full((n_dims,), log_lo), jnp.log(jnp.min(lambda_grid))[None]])
    hi = jnp.concatenate([jnp.full((n_dims,), log_hi), jnp.log(jnp.max(lambda_grid))[None]])
    tol = static.per_dim_tol * ln10

    def cv_score(theta):
        score = _cv_scores(d, _widths(sigma0, jnp.exp(theta[:n_dims])), jnp.exp(theta[n_dims:]))[0]
        return jnp.where(jnp.isfinite(score), score, jnp.inf)  # a non-finite score never wins a comparison

    def cond(carry):
        i, _, step, *_ = carry
        return (i < static.per_dim_passes * n_coords) & jnp.any(step >= tol)

    def body(carry):
        i, theta, step, direction, failed, best = carry
        c = i % n_coords
        e = jax.nn.one_hot(c, n_coords, dtype=dtype)
        # At a bound the remembered direction would re-score theta itself: the other one is tried instead.
        at_bound = jnp.clip(theta + direction[c] * step[c] * e, lo, hi)[c] == theta[c]
        sign = jnp.where(at_bound, -direction[c], direction[c])
        cand = jnp.clip(theta + sign * step[c] * e, lo, hi)
        live = (cand[c] != theta[c]) & (step[c] >= tol)
        score = jnp.where(live, cv_score(cand), jnp.inf)
        accept = score < best - _min_decrease(best)
        # A failure reverses the direction; the second failure in a row (both directions) halves the step.
        halve = live & ~accept & failed[c]
        step = step.at[c].multiply(jnp.where(accept, 2.0, jnp.where(halve, 0.5, 1.0)))
        direction = direction.at[c].set(jnp.where(accept | ~live, sign, -sign))
        failed = failed.at[c].set(live & ~accept & ~failed[c])
        return i + 1, jnp.where(accept, cand, theta), step, direction, failed, jnp.where(accept, score, best)

    theta0 = jnp.concatenate([jnp.zeros((n_dims,), dtype), jnp.log(lambda_grid[cv.lambda_index])[None]])
    step0 = jnp.full((n_coords,), static.per_dim_step * ln10, dtype)
    # wider (and a larger lambda) first: the smoother model is the first candidate
    start = (jnp.asarray(0, jnp.int32), theta0, step0, jnp.ones((n_coords,), dtype), jnp.zeros((n_coords,), bool),
             shared_score)
    steps, theta, _, _, _, best = jax.lax.while_loop(cond, body, start)
    scales = jnp.exp(theta[:n_dims])
    widths = _widths(sigma0, scales)
    grid = _cv_scores(d, widths, lambda_grid)  # [n_lambda]
    j = jnp.argmin(grid)
    # exp(log lambda*) need not round back to lambda*: the start's lambda is kept exactly where no step beat it.
    lam_steps = jnp.where(best < shared_score, jnp.exp(theta[n_dims]), lambda_grid[cv.lambda_index])
    take_grid = grid[j] < best - _min_decrease(best)
    lam = jnp.where(take_grid, lambda_grid[j], lam_steps)
    best = jnp.where(take_grid, grid[j], best)
    model = fit(x, y, sample_weight, x[centre_idx], y[centre_idx], kernel_mask, widths, lam)
    # A constant dimension (sd 0) is off at any width: its kernel factor is exactly constant over the data.
    sd = jnp.sqrt(jnp.concatenate([weighted_moments(x, sample_weight)[1], weighted_moments(y, sample_weight)[1]]))
    off = widths >= OFF_SPREADS * sd
    return model, PerDimResult(scales=scales, off=off, score=best, shared_score=shared_score, steps=steps)
