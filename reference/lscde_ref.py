"""Float64 NumPy oracle for LSCDE (Sugiyama et al. 2010; paper eq. 3-7; docs/design.md 3.1-3.2).

Shapes: x [n, dx] expert features, y [n, dy] agent features, u [b, dx] and v [b, dy] kernel centres,
alpha [b]. Everything is computed literally (not in log space), so a log-space kernel is checked against the
plain formula; where the literal formula breaks down (Z(x) underflows to 0) the functions say what they do.
"""

from __future__ import annotations

import numpy as np

#: The reference code's density floor, a fixed constant (not the dtype's epsilon, docs/design.md 3.1).
DENSITY_FLOOR = 2.2e-16


def _as_2d(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    return a[:, None] if a.ndim == 1 else a


def sqdist(a, b) -> np.ndarray:
    """Squared Euclidean distances |a_i - b_j|^2, [n, m]."""
    a = _as_2d(a)
    b = _as_2d(b)
    # Explicit differences rather than the |a|^2 - 2ab + |b|^2 expansion: an exact 0 at a == b matters here,
    # because every held-out sample is also a centre when b = n_c.
    return ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)


def kernel(x, u, sigma) -> np.ndarray:
    """k(x_i, u_l) = exp(-|x_i - u_l|^2 / 2 sigma^2), [n, b] (the x-part of eq. 5)."""
    return np.exp(-sqdist(x, u) / (2.0 * sigma**2))


def basis(x, y, u, v, sigma) -> np.ndarray:
    """phi_l(x_i, y_i) = k(x_i, u_l) exp(-|y_i - v_l|^2 / 2 sigma^2), [n, b] (eq. 5)."""
    return kernel(x, u, sigma) * kernel(y, v, sigma)


def design(x, y, u, v, sigma) -> tuple[np.ndarray, np.ndarray]:
    """LSCDE's quadratic problem (Sugiyama et al. 2010, eq. 9-10; docs/design.md 3.1).

    H_ll' = (sqrt(pi) sigma)^dy exp(-|v_l - v_l'|^2 / 4 sigma^2) * mean_i k(x_i,u_l) k(x_i,u_l'),
    h_l   = mean_i phi_l(x_i, y_i).

    The y-factor of H is the closed-form integral over y of the product of two Gaussians of width sigma.
    Returns (H [b, b], h [b]).
    """
    x = _as_2d(x)
    y = _as_2d(y)
    v = _as_2d(v)
    dy = y.shape[1]
    n = x.shape[0]
    kx = kernel(x, u, sigma)
    hy = (np.sqrt(np.pi) * sigma) ** dy * np.exp(-sqdist(v, v) / (4.0 * sigma**2))
    H = hy * (kx.T @ kx) / n
    h = (kx * kernel(y, v, sigma)).mean(axis=0)
    return H, h


def fit(x, y, u, v, sigma, lam) -> np.ndarray:
    """alpha = max(0, (H + lambda I)^-1 h) (Sugiyama et al. 2010, eq. 11-12; docs/design.md 3.1)."""
    H, h = design(x, y, u, v, sigma)
    alpha = np.linalg.solve(H + lam * np.eye(H.shape[0]), h)
    return np.maximum(alpha, 0.0)


def normaliser(x, u, alpha, sigma, dy: int) -> np.ndarray:
    """Z(x) = int alpha^T phi(x, y) dy = (sqrt(2 pi) sigma)^dy sum_l alpha_l k(x, u_l), [n] (eq. 6)."""
    return (np.sqrt(2.0 * np.pi) * sigma) ** dy * (kernel(x, u, sigma) @ np.asarray(alpha, dtype=np.float64))


def density(x, y, u, v, alpha, sigma) -> np.ndarray:
    """p(y_i | x_i) = alpha^T phi(x_i, y_i) / Z(x_i), [n] (eq. 4 normalised as in eq. 6).

    Where Z(x_i) is 0 (all alpha 0, or every kernel underflowed) the density is returned as 0, which the CV
    score then floors; the literal formula would give 0/0.
    """
    y = _as_2d(y)
    alpha = np.asarray(alpha, dtype=np.float64)
    num = basis(x, y, u, v, sigma) @ alpha
    z = normaliser(x, u, alpha, sigma, y.shape[1])
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where(z > 0.0, num / np.where(z > 0.0, z, 1.0), 0.0)
    return p


def _nearest_centre(x, u, alpha) -> np.ndarray:
    """Nearest centre to each x, among those with alpha > 0 when there are any (the fallback of docs/design.md 3.1).

    Restricting to alpha > 0 is the limit of the eq. 7 weights as the kernels shrink, so the fallback is the
    continuous extension of the formula; with all alpha 0 every centre is a candidate.
    """
    d = sqdist(x, u)
    pos = np.asarray(alpha) > 0.0
    if pos.any():
        d = np.where(pos[None, :], d, np.inf)
    return np.argmin(d, axis=1)


def conditional_mean(x, u, v, alpha, sigma, return_fallback: bool = False):
    """m(x) = sum_j alpha_j k(x,u_j) v_j / sum_k alpha_k k(x,u_k), the summand of eq. 7, [n, dy].

    Eq. 7 is the average of m over the demonstration samples. Computed by the literal formula; where the
    denominator is 0 (all alpha 0, or Z(x) underflows) m falls back to the v of the nearest centre
    (docs/design.md 3.1). With return_fallback, also returns the boolean mask [n] of samples that fell back.
    """
    x = _as_2d(x)
    v = _as_2d(v)
    alpha = np.asarray(alpha, dtype=np.float64)
    w = kernel(x, u, sigma) * alpha[None, :]
    den = w.sum(axis=1)
    fb = ~(den > 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = (w @ v) / den[:, None]
    if fb.any():
        m[fb] = v[_nearest_centre(x[fb], u, alpha)]
    return (m, fb) if return_fallback else m


def density_over_states(x, u, v, alpha, sigma, states) -> np.ndarray:
    """q_s(x) = p(y_s | x) / sum_s' p(y_s' | x): the LSCDE density at each agent state, normalised
    over the states.

    The `density` expectation of onehot features (docs/design.md 3.2): the expected indicator of each agent state
    under the model restricted to the finite set of states. Z(x) cancels in the normalisation. x may be one
    sample [dx] (returns [n_states]) or [n, dx] (returns [n, n_states]). Where every term underflows, q is
    onehot at the state nearest to the v of the nearest centre (the fallback of docs/design.md 3.1).
    """
    single = np.asarray(x).ndim == 1
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    states = _as_2d(states)
    v = _as_2d(v)
    alpha = np.asarray(alpha, dtype=np.float64)
    w = kernel(x, u, sigma) * alpha[None, :]  # [n, b]
    num = w @ kernel(states, v, sigma).T  # [n, S]
    tot = num.sum(axis=1)
    fb = ~(tot > 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = num / tot[:, None]
    if fb.any():
        c = _nearest_centre(x[fb], u, alpha)
        s = np.argmin(sqdist(v[c], states), axis=1)
        q[fb] = 0.0
        q[np.flatnonzero(fb), s] = 1.0
    return q[0] if single else q


def cv_score(x, y, u, v, alpha, sigma) -> float:
    """Held-out score: -mean_i log(max(p(y_i|x_i), 2.2e-16)) (the reference code's default; docs/design.md 3.1)."""
    p = density(x, y, u, v, alpha, sigma)
    return float(-np.mean(np.log(np.maximum(p, DENSITY_FLOOR))))


def cross_validate(
    x,
    y,
    fold_ids,
    centre_idx,
    sigma_grid,
    lambda_grid,
    n_folds: int,
    mask_heldout_centres: bool = False,
) -> tuple[float, float, np.ndarray]:
    """K-fold cross-validation of (sigma, lambda) for LSCDE (docs/design.md 3.1).

    Centres (u, v) = (x, y)[centre_idx] are fixed across folds. For each sigma, fold k and lambda, alpha is
    fitted on the samples with fold_ids != k and scored on the rest; scores [n_sigma, n_lambda] are the mean
    over folds. The choice is the first minimum in row-major order. With mask_heldout_centres, the kernels
    whose centre is a held-out sample of fold k are left out of that fold's fit (and hence of its density).
    Returns (sigma, lambda, scores).
    """
    x = _as_2d(x)
    y = _as_2d(y)
    fold_ids = np.asarray(fold_ids)
    centre_idx = np.asarray(centre_idx)
    sigma_grid = np.asarray(sigma_grid, dtype=np.float64)
    lambda_grid = np.asarray(lambda_grid, dtype=np.float64)
    u, v = x[centre_idx], y[centre_idx]
    scores = np.zeros((sigma_grid.size, lambda_grid.size))
    for i, sigma in enumerate(sigma_grid):
        for k in range(n_folds):
            test = fold_ids == k
            train = ~test
            if not test.any() or not train.any():
                raise ValueError(f"fold {k} leaves an empty training or held-out set")
            keep = fold_ids[centre_idx] != k if mask_heldout_centres else np.ones(centre_idx.size, bool)
            uk, vk = u[keep], v[keep]
            H, h = design(x[train], y[train], uk, vk, sigma)
            eye = np.eye(H.shape[0])
            for j, lam in enumerate(lambda_grid):
                alpha = np.maximum(np.linalg.solve(H + lam * eye, h), 0.0)
                scores[i, j] += cv_score(x[test], y[test], uk, vk, alpha, sigma)
    scores /= n_folds
    i, j = np.unravel_index(np.argmin(scores), scores.shape)
    return float(sigma_grid[i]), float(lambda_grid[j]), scores


def fit_cv(x, y, fold_ids, centre_idx, sigma_grid, lambda_grid, n_folds: int, mask_heldout_centres=False):
    """Cross-validate, then refit on all samples (Algorithm 1, line 3).

    Returns dict(alpha, u, v, sigma, lam, scores).
    """
    x = _as_2d(x)
    y = _as_2d(y)
    sigma, lam, scores = cross_validate(
        x, y, fold_ids, centre_idx, sigma_grid, lambda_grid, n_folds, mask_heldout_centres
    )
    u, v = x[centre_idx], y[centre_idx]
    alpha = fit(x, y, u, v, sigma, lam)
    return dict(alpha=alpha, u=u, v=v, sigma=sigma, lam=lam, scores=scores)


# ---------------------------------------------------------------- per-dimension widths (beyond eq. 5)
# widths: [dx + dy], expert dimensions first. Written as products over dimensions of 1-D Gaussians, so the
# kernel's per-dimension form is checked against its factorisation.


def _gauss_1d(a, b, width) -> np.ndarray:
    """exp(-(a_i - b_j)^2 / 2 width^2) for one coordinate, [n, m]."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return np.exp(-((a[:, None] - b[None, :]) ** 2) / (2.0 * width**2))


def kernel_pd(x, u, widths) -> np.ndarray:
    """prod_d exp(-(x_id - u_ld)^2 / 2 w_d^2), [n, b]."""
    x, u = _as_2d(x), _as_2d(u)
    out = np.ones((x.shape[0], u.shape[0]))
    for d in range(x.shape[1]):
        out *= _gauss_1d(x[:, d], u[:, d], widths[d])
    return out


def design_pd(x, y, u, v, widths) -> tuple[np.ndarray, np.ndarray]:
    """H, h with per-dimension widths: the y-integral of two Gaussians per agent dimension e is
    sqrt(pi) w_e exp(-(v_le - v_l'e)^2 / 4 w_e^2)."""
    x, y, v = _as_2d(x), _as_2d(y), _as_2d(v)
    dx = x.shape[1]
    wx, wy = np.asarray(widths[:dx], float), np.asarray(widths[dx:], float)
    kx = kernel_pd(x, u, wx)
    hy = np.ones((v.shape[0], v.shape[0]))
    for e in range(y.shape[1]):
        hy *= np.sqrt(np.pi) * wy[e] * _gauss_1d(v[:, e], v[:, e], np.sqrt(2.0) * wy[e])
    H = hy * (kx.T @ kx) / x.shape[0]
    h = (kx * kernel_pd(y, v, wy)).mean(axis=0)
    return H, h


def fit_pd(x, y, u, v, widths, lam) -> np.ndarray:
    H, h = design_pd(x, y, u, v, widths)
    return np.maximum(np.linalg.solve(H + lam * np.eye(H.shape[0]), h), 0.0)


def density_pd(x, y, u, v, alpha, widths) -> np.ndarray:
    """p(y_i|x_i) = sum_l alpha_l k(x_i,u_l) k(y_i,v_l) / (prod_e sqrt(2 pi) w_e sum_l alpha_l k(x_i,u_l))."""
    x, y = _as_2d(x), _as_2d(y)
    dx = x.shape[1]
    wx, wy = np.asarray(widths[:dx], float), np.asarray(widths[dx:], float)
    alpha = np.asarray(alpha, dtype=np.float64)
    kx = kernel_pd(x, u, wx)
    num = (kx * kernel_pd(y, v, wy)) @ alpha
    z = np.prod(np.sqrt(2.0 * np.pi) * wy) * (kx @ alpha)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(z > 0.0, num / np.where(z > 0.0, z, 1.0), 0.0)


def conditional_mean_pd(x, u, v, alpha, widths) -> np.ndarray:
    """m(x) of eq. 7 with per-dimension expert widths, [n, dy] (no fallback: callers keep Z(x) > 0)."""
    x = _as_2d(x)
    w = kernel_pd(x, u, np.asarray(widths[: x.shape[1]], float)) * np.asarray(alpha, float)[None, :]
    return (w @ _as_2d(v)) / w.sum(axis=1, keepdims=True)


def cv_scores_pd(x, y, fold_ids, centre_idx, widths, lambda_grid, n_folds: int) -> np.ndarray:
    """Held-out -mean log p per lambda [n_lambda], mean over folds, at fixed per-dimension widths."""
    x, y = _as_2d(x), _as_2d(y)
    fold_ids = np.asarray(fold_ids)
    u, v = x[np.asarray(centre_idx)], y[np.asarray(centre_idx)]
    scores = np.zeros(len(lambda_grid))
    for k in range(n_folds):
        test = fold_ids == k
        H, h = design_pd(x[~test], y[~test], u, v, widths)
        for j, lam in enumerate(lambda_grid):
            alpha = np.maximum(np.linalg.solve(H + lam * np.eye(H.shape[0]), h), 0.0)
            p = density_pd(x[test], y[test], u, v, alpha, widths)
            scores[j] += -np.mean(np.log(np.maximum(p, DENSITY_FLOOR)))
    return scores / n_folds


def refine_per_dim(x, y, fold_ids, centre_idx, sigma0, lambda_index0, start_score, lambda_grid, n_folds: int,
                   n_passes: int, step: float, tol: float, scale_range, width_range=(1e-6, 1e6),
                   min_decrease: float = 1e-4) -> dict:
    """Compass search of theta = (log s_1 .. log s_D, log lambda) (widths s_d sigma0), from s = 1 and the shared
    optimum's lambda and score, written as a plain loop: the passes visit the D + 1 coordinates in turn and each
    visit scores theta + d_c h_c e_c (d_c = +1 at first; the opposite sign where the bounds would clip the step
    to nothing). A score lower than the best so far by min_decrease x max(1, |best|) moves theta there and doubles
    h_c; otherwise d_c
    flips and the second failure in a row halves h_c. A coordinate with h_c < tol decades is not tried, and the
    loop ends once no coordinate is left. Then the whole lambda grid at the chosen widths. Returns dict(scales,
    lam, score, alpha, steps) with alpha refitted on all samples."""
    x, y = _as_2d(x), _as_2d(y)
    n_dims = x.shape[1] + y.shape[1]
    n_coords = n_dims + 1
    ln10 = np.log(10.0)
    lo = np.r_[np.full(n_dims, np.log(scale_range[0])), np.log(np.min(lambda_grid))]
    hi = np.r_[np.full(n_dims, np.log(scale_range[1])), np.log(np.max(lambda_grid))]
    lam0 = float(lambda_grid[lambda_index0])
    theta = np.r_[np.zeros(n_dims), np.log(lam0)]
    h = np.full(n_coords, step * ln10)
    direction = np.ones(n_coords)
    failed = np.zeros(n_coords, bool)
    best = float(start_score)

    def widths_of(t):
        return np.clip(sigma0 * np.exp(t[:n_dims]), *width_range)

    def moved(c, sign):
        t = theta.copy()
        t[c] = np.clip(t[c] + sign * h[c], lo[c], hi[c])
        return t

    steps = 0
    for i in range(n_passes * n_coords):
        if np.all(h < tol * ln10):
            break
        steps += 1
        c = i % n_coords
        if h[c] < tol * ln10:
            continue
        sign = direction[c] if moved(c, direction[c])[c] != theta[c] else -direction[c]
        t = moved(c, sign)
        if t[c] == theta[c]:  # no room either way
            failed[c] = False
            continue
        score = cv_scores_pd(x, y, fold_ids, centre_idx, widths_of(t), [np.exp(t[n_dims])], n_folds)[0]
        if score < best - min_decrease * max(1.0, abs(best)):
            theta, best = t, score
            h[c] *= 2.0
            direction[c], failed[c] = sign, False
        else:
            direction[c] = -sign
            if failed[c]:
                h[c] *= 0.5
            failed[c] = not failed[c]
    widths = widths_of(theta)
    grid = cv_scores_pd(x, y, fold_ids, centre_idx, widths, lambda_grid, n_folds)
    j = int(np.argmin(grid))
    lam = float(np.exp(theta[n_dims])) if best < start_score else lam0
    if grid[j] < best - min_decrease * max(1.0, abs(best)):
        lam, best = float(lambda_grid[j]), float(grid[j])
    u, v = x[np.asarray(centre_idx)], y[np.asarray(centre_idx)]
    alpha = fit_pd(x, y, u, v, widths, lam)
    return dict(scales=np.exp(theta[:n_dims]), lam=lam, score=best, alpha=alpha, steps=steps)
