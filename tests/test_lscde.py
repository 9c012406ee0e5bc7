"""LSCDE kernels (jaxal/core/lscde.py) against the float64 NumPy oracle reference/lscde_ref.py, the literal
formulas of eq. 5-7, numerical integrals, and a known conditional density (docs/design.md 3.1-3.2)."""


import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxal.core import lscde
from reference import lscde_ref

SIGMA_GRID = np.logspace(-1.5, 1.5, 9)
LAMBDA_GRID = np.logspace(-3, 1, 9)
# Most tests share one shape (n = 40 samples, dx = 3, dy = 2, b = 15 kernels, 7 sigmas) so that they share compiles.
N, DX, DY, B = 40, 3, 2, 15
SIGMA_GRID7 = np.logspace(-1.5, 1.5, 7)


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


def _data(seed=0, n=N, dx=DX, dy=DY, b=B, noise=0.3):
    """Paired samples with y a noisy function of x, and b centres drawn among them."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, 3.0, (n, dx))
    mix = rng.normal(0.0, 1.0, (dx, dy))
    y = np.sin(x @ mix) + x @ mix / dx + noise * rng.standard_normal((n, dy))
    centre_idx = rng.choice(n, b, replace=False)
    return x, y, centre_idx


def _model(alpha, u, v, sigma, lam=0.1, kernel_mask=None):
    alpha = jnp.asarray(alpha)
    mask = jnp.ones_like(alpha) if kernel_mask is None else jnp.asarray(kernel_mask)
    return lscde.LSCDEModel(alpha, jnp.asarray(u), jnp.asarray(v), mask, jnp.asarray(sigma), jnp.asarray(lam))


# Jitted once per shape and dtype (x64 or not): eager op-by-op dispatch would compile every primitive separately.
_design = jax.jit(lscde.design_matrices)
_fit = jax.jit(lscde.fit)
_cv = jax.jit(lscde.cross_validate, static_argnames=("static",))
_log_density_v = jax.jit(jax.vmap(lscde.log_density, in_axes=(None, 0, 0)))
_cond_mean_v = jax.jit(jax.vmap(lscde.conditional_mean, in_axes=(None, 0)))
_weights_v = jax.jit(jax.vmap(lscde.mixture_weights, in_axes=(None, 0)))


def _log_density(model, x, y):
    return np.asarray(_log_density_v(model, x, y))


def _cond_mean(model, x):
    return np.asarray(_cond_mean_v(model, x))


def _weights(model, x):
    w, fb = _weights_v(model, x)
    return np.asarray(w), np.asarray(fb)


# ---------------------------------------------------------------- against the float64 oracle


@pytest.mark.parametrize("dx,dy,sigma", [(DX, DY, 0.7), (1, 1, 0.3), (2, 3, 1.5)])
def test_lscde__design_matrices_match_reference(x64, dx, dy, sigma):
    x, y, ci = _data(dx=dx, dy=dy)
    H, h = _design(x, y, np.ones(N), x[ci], y[ci], np.ones(B), sigma)
    assert H.dtype == jnp.float64
    H_ref, h_ref = lscde_ref.design(x, y, x[ci], y[ci], sigma)
    np.testing.assert_allclose(H, H_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(h, h_ref, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("lam", [1e-3, 0.1, 1.0])
def test_lscde__fit_matches_reference(x64, lam):
    x, y, ci = _data()
    model = _fit(x, y, np.ones(N), x[ci], y[ci], np.ones(B), 0.7, lam)
    alpha_ref = lscde_ref.fit(x, y, x[ci], y[ci], 0.7, lam)
    assert (alpha_ref > 0).any()
    if lam == 1e-3:
        assert (alpha_ref == 0).any()  # the clipping at 0 is exercised
    np.testing.assert_allclose(model.alpha, alpha_ref, rtol=1e-10, atol=1e-13)
    assert float(model.sigma) == 0.7 and float(model.lam) == lam


def test_lscde__log_density_weights_and_mean_match_reference(x64):
    x, y, ci = _data(seed=1)
    u, v, sigma = x[ci], y[ci], 0.6
    alpha = lscde_ref.fit(x, y, u, v, sigma, 0.05)
    model = _model(alpha, u, v, sigma)
    rng = np.random.default_rng(5)
    xq = rng.uniform(-0.5, 3.5, (N, DX))
    yq = y + 0.5 * rng.standard_normal((N, DY))
    np.testing.assert_allclose(
        _log_density(model, xq, yq), np.log(lscde_ref.density(xq, yq, u, v, alpha, sigma)), rtol=1e-11, atol=1e-11
    )
    # eq. 7 weights against the literal ratio alpha_j k(x, u_j) / sum_k alpha_k k(x, u_k)
    k = lscde_ref.kernel(xq, u, sigma) * alpha[None, :]
    w, fb = _weights(model, xq)
    np.testing.assert_allclose(w, k / k.sum(1, keepdims=True), rtol=1e-11, atol=1e-15)
    assert not fb.any()
    np.testing.assert_allclose(
        _cond_mean(model, xq), lscde_ref.conditional_mean(xq, u, v, alpha, sigma), rtol=1e-11, atol=1e-12
    )
    p_ref = lscde_ref.density(xq[3:4], yq[3:4], u, v, alpha, sigma)[0]
    np.testing.assert_allclose(jax.jit(lscde.density)(model, xq[3], yq[3]), p_ref, rtol=1e-11)


def test_lscde__eq7_against_the_literal_formula(x64):
    """f_hat of eq. 7 = (1/MH) sum_{m,t} sum_j alpha_j k(x_mt, u_j) v_j / sum_k alpha_k k(x_mt, u_k), written out."""
    x, y, ci = _data(seed=2)
    u, v, sigma = x[ci], y[ci], 0.5
    model = _fit(x, y, np.ones(N), u, v, np.ones(B), sigma, 0.1)
    alpha = np.asarray(model.alpha)
    demos = np.random.default_rng(3).uniform(0, 3, (5, N // 5, DX))
    total = np.zeros(DY)
    for m in range(demos.shape[0]):
        for t in range(demos.shape[1]):
            num, den = np.zeros(DY), 0.0
            for j in range(B):
                kj = np.exp(-np.sum((demos[m, t] - u[j]) ** 2) / (2 * sigma**2))
                num += alpha[j] * kj * v[j]
                den += alpha[j] * kj
            total += num / den
    eq7 = _cond_mean(model, demos.reshape(-1, DX)).mean(0)
    np.testing.assert_allclose(eq7, total / N, rtol=1e-12)


@pytest.mark.parametrize("mask_heldout_centres", [False, True])
def test_lscde__cross_validate_matches_reference(x64, mask_heldout_centres):
    x, y, ci = _data(seed=4)
    folds = np.arange(N) % 5
    if mask_heldout_centres:
        sigma_grid = SIGMA_GRID7
    else:
        # With every held-out sample also a centre, small sigmas leave the held-out centres' alpha at rounding
        # noise (+-1e-30 or exactly 0 depending on the solver), which decides whether the held-out density is
        # 1/(2 pi sigma^2)^(dy/2) or ~0. Two correct solvers disagree there, so compare where it is well posed.
        sigma_grid = np.logspace(-0.5, 1.5, 7)
    model, cv = _cv(lscde.LSCDEData(x, y, np.ones(N), folds, ci, np.ones(B)), lscde.LSCDEHyper(sigma_grid, LAMBDA_GRID),
                    lscde.LSCDEStatic(5, mask_heldout_centres=mask_heldout_centres))
    ref = lscde_ref.fit_cv(x, y, folds, ci, sigma_grid, LAMBDA_GRID, 5, mask_heldout_centres=mask_heldout_centres)
    np.testing.assert_allclose(cv.scores, ref["scores"], rtol=1e-9, atol=1e-9)
    assert float(model.sigma) == ref["sigma"] and float(model.lam) == ref["lam"]
    si, li = int(cv.sigma_index), int(cv.lambda_index)
    assert float(sigma_grid[si]) == ref["sigma"] and float(LAMBDA_GRID[li]) == ref["lam"]
    np.testing.assert_allclose(model.alpha, ref["alpha"], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(model.u, ref["u"])
    np.testing.assert_array_equal(model.v, ref["v"])
    assert bool(cv.sigma_at_edge) == (si in (0, sigma_grid.size - 1))
    assert bool(cv.lambda_at_edge) == (li in (0, LAMBDA_GRID.size - 1))


def test_lscde__cross_validate_squared_score_is_the_integrated_squared_loss(x64):
    """score='squared' = 1/2 mean_i int p_hat(y|x_i)^2 dy - mean_i p_hat(y_i|x_i), p_hat = alpha^T phi unnormalised
    (Sugiyama et al. 2010, eq. 16), written out by numerical integration over y (dy = 1)."""
    x, y, ci = _data(seed=6, n=24, dx=1, dy=1, b=8)
    folds = np.arange(24) % 3
    sg, lg = np.array([0.4, 0.8]), np.array([0.01, 0.3])
    _, cv = _cv(lscde.LSCDEData(x, y, np.ones(24), folds, ci, np.ones(8)), lscde.LSCDEHyper(sg, lg),
                lscde.LSCDEStatic(3, score="squared"))
    u, v = x[ci], y[ci]
    grid = np.linspace(-10, 12, 4401)[:, None]
    dyg = grid[1, 0] - grid[0, 0]
    expect = np.zeros((2, 2))
    for i, sigma in enumerate(sg):
        for k in range(3):
            tr, te = folds != k, folds == k
            for j, lam in enumerate(lg):
                alpha = lscde_ref.fit(x[tr], y[tr], u, v, sigma, lam)
                sq = [
                    np.sum((lscde_ref.basis(np.repeat(xi[None], len(grid), 0), grid, u, v, sigma) @ alpha) ** 2) * dyg
                    for xi in x[te]
                ]
                fit_term = lscde_ref.basis(x[te], y[te], u, v, sigma) @ alpha
                expect[i, j] += (0.5 * np.mean(sq) - np.mean(fit_term)) / 3
    np.testing.assert_allclose(cv.scores, expect, rtol=1e-7, atol=1e-10)


def test_lscde__float32_matches_reference_loosely():
    x, y, ci = _data(seed=7)
    x32, y32 = x.astype(np.float32), y.astype(np.float32)
    ones_n, ones_b = np.ones(N, np.float32), np.ones(B, np.float32)
    H, h = _design(x32, y32, ones_n, x32[ci], y32[ci], ones_b, np.float32(0.7))
    assert H.dtype == jnp.float32
    H_ref, h_ref = lscde_ref.design(x32, y32, x32[ci], y32[ci], 0.7)
    np.testing.assert_allclose(H, H_ref, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(h, h_ref, rtol=1e-5, atol=1e-7)
    model = _fit(x32, y32, ones_n, x32[ci], y32[ci], ones_b, np.float32(0.7), np.float32(0.3))
    alpha_ref = lscde_ref.fit(x32, y32, x32[ci], y32[ci], 0.7, 0.3)
    np.testing.assert_allclose(model.alpha, alpha_ref, rtol=0, atol=1e-4 * np.abs(alpha_ref).max())
    xq, yq = x32 + 0.1, y32
    ld_ref = np.log(lscde_ref.density(xq, yq, x32[ci], y32[ci], alpha_ref, 0.7))
    cm_ref = lscde_ref.conditional_mean(xq, x32[ci], y32[ci], alpha_ref, 0.7)
    np.testing.assert_allclose(_log_density(model, xq, yq), ld_ref, rtol=0, atol=2e-3)
    np.testing.assert_allclose(_cond_mean(model, xq), cm_ref, rtol=0, atol=2e-3)
    # the whole CV in float32 scores like float64 (held-out centres masked: well posed at every sigma)
    folds = np.arange(N) % 5
    hyper32 = lscde.LSCDEHyper(SIGMA_GRID7.astype(np.float32), LAMBDA_GRID.astype(np.float32))
    _, cv32 = _cv(lscde.LSCDEData(x32, y32, ones_n, folds, ci, ones_b), hyper32,
                  lscde.LSCDEStatic(5, mask_heldout_centres=True))
    ref = lscde_ref.fit_cv(x, y, folds, ci, SIGMA_GRID7, LAMBDA_GRID, 5, mask_heldout_centres=True)
    # Compared where float32 can resolve the problem at all: (a) at the smallest sigma the held-out densities sit
    # near the 2.2e-16 floor, where float32 rounding noise in alpha (~1e-7 of max alpha) decides the score; (b) at
    # the largest sigma and smallest lambdas cond(H + lambda I) exceeds 1 / eps_float32 (4e7 at sigma 31.6,
    # lambda 1e-3), where no float32 solve is accurate (seen: a Cholesky solve scored 14.2 against 8.7 there).
    eps32 = np.finfo(np.float32).eps
    cond = np.zeros((SIGMA_GRID7.size, LAMBDA_GRID.size))
    for i, sigma in enumerate(SIGMA_GRID7):
        for k in range(5):
            keep = folds[ci] != k
            H_k, _ = lscde_ref.design(x[folds != k], y[folds != k], x[ci][keep], y[ci][keep], sigma)
            ev = np.linalg.eigvalsh(H_k)
            cond[i] = np.maximum(cond[i], (ev.max() + LAMBDA_GRID) / (ev.min() + LAMBDA_GRID))
    resolvable = cond * eps32 < 1.0
    resolvable[0] = False
    assert np.all(np.asarray(cv32.scores[0]) > 30.0) and np.all(ref["scores"][0] > 30.0)
    assert resolvable.sum() >= 40  # most of the grid is compared
    np.testing.assert_allclose(np.asarray(cv32.scores)[resolvable], ref["scores"][resolvable], rtol=1e-4, atol=1e-4)
    assert float(SIGMA_GRID7[int(cv32.sigma_index)]) == ref["sigma"]


# ---------------------------------------------------------------- a known conditional density


def test_lscde__recovers_a_known_conditional_density(x64):
    """y = x + N(0, 0.3^2): after CV, E[y|x] ~ x in the interior, the density is close to N(x, 0.3^2) and
    integrates to 1 over y (the normaliser Z(x) is right), with its numerical mean equal to eq. 7's m(x)."""
    rng = np.random.default_rng(11)
    n, b = 150, 60
    x = rng.uniform(-2, 2, (n, 1))
    y = x + 0.3 * rng.standard_normal((n, 1))
    ci = rng.choice(n, b, replace=False)
    model, _ = _cv(lscde.LSCDEData(x, y, np.ones(n), np.arange(n) % 5, ci, np.ones(b)),
                   lscde.LSCDEHyper(SIGMA_GRID, LAMBDA_GRID),
                   lscde.LSCDEStatic(5))
    assert 0.1 < float(model.sigma) < 1.0
    grid = np.linspace(-7, 7, 1401)
    dyg = grid[1] - grid[0]
    x0s = np.linspace(-1.5, 1.5, 13)
    means = _cond_mean(model, x0s[:, None])[:, 0]
    assert np.mean(np.abs(means - x0s)) < 0.12 and np.max(np.abs(means - x0s)) < 0.3
    for x0, m in zip(x0s[::3], means[::3], strict=True):
        p = np.exp(_log_density(model, np.full((grid.size, 1), x0), grid[:, None]))
        assert np.all(p >= 0) and np.all(np.isfinite(p))
        np.testing.assert_allclose(p.sum() * dyg, 1.0, atol=1e-9)
        np.testing.assert_allclose((grid * p).sum() * dyg, m, atol=1e-9)
        true = np.exp(-((grid - x0) ** 2) / (2 * 0.09)) / np.sqrt(2 * np.pi * 0.09)
        assert 0.5 * np.abs(p - true).sum() * dyg < 0.3  # total variation distance


def test_lscde__density_normalises_in_two_dimensions(x64):
    x, y, ci = _data(seed=8)
    model = _fit(x, y, np.ones(N), x[ci], y[ci], np.ones(B), 0.6, 0.05)
    g = np.linspace(-6, 8, 201)
    yy = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    for i in (0, 7):
        p = np.exp(_log_density(model, np.repeat(x[i : i + 1], len(yy), 0), yy))
        np.testing.assert_allclose(p.sum() * (g[1] - g[0]) ** 2, 1.0, atol=1e-7)


# ---------------------------------------------------------------- padding and masking


def _pad(x, y, ci, n_extra, b_extra, seed=0):
    """Insert zero-weight garbage samples at random positions, and masked kernels among the real ones."""
    rng = np.random.default_rng(seed)
    n, b = x.shape[0], ci.size
    n_pad = n + n_extra
    real = np.sort(rng.choice(n_pad, n, replace=False))
    xp = rng.normal(50.0, 10.0, (n_pad, x.shape[1]))
    yp = rng.normal(-50.0, 10.0, (n_pad, y.shape[1]))
    xp[real], yp[real] = x, y
    weight = np.zeros(n_pad)
    weight[real] = 1.0
    b_pad = b + b_extra
    kreal = np.sort(rng.choice(b_pad, b, replace=False))
    cip = rng.integers(0, n_pad, b_pad)  # padded kernels point anywhere, garbage samples included
    cip[kreal] = real[ci]
    kmask = np.zeros(b_pad)
    kmask[kreal] = 1.0
    return xp, yp, weight, real, cip, kmask, kreal


def test_lscde__padded_and_masked_fit_equals_unpadded(x64):
    x, y, ci = _data(seed=9)
    xp, yp, weight, real, cip, kmask, kreal = _pad(x, y, ci, n_extra=13, b_extra=9)
    sigma, lam = 0.8, 0.05
    m0 = _fit(x, y, np.ones(N), x[ci], y[ci], np.ones(B), sigma, lam)
    m1 = _fit(xp, yp, weight, xp[cip], yp[cip], kmask, sigma, lam)
    np.testing.assert_allclose(m1.alpha[kreal], m0.alpha, rtol=1e-11, atol=1e-14)
    assert np.all(np.delete(np.asarray(m1.alpha), kreal) == 0.0)
    # eq. 7 and the density are the same at any query point
    xq = np.random.default_rng(1).uniform(-1, 4, (N, DX))
    np.testing.assert_allclose(_cond_mean(m1, xq), _cond_mean(m0, xq), rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(_log_density(m1, xq, y), _log_density(m0, xq, y), rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("mask_heldout_centres", [False, True])
def test_lscde__padded_cross_validation_equals_unpadded(x64, mask_heldout_centres):
    x, y, ci = _data(seed=10)
    xp, yp, weight, real, cip, kmask, kreal = _pad(x, y, ci, n_extra=13, b_extra=9, seed=3)
    folds = np.arange(N) % 5
    folds_p = np.random.default_rng(2).integers(0, 5, xp.shape[0])  # padded samples sit in arbitrary folds
    folds_p[real] = folds
    sg = np.logspace(-0.5, 1.5, 7)
    m0, cv0 = _cv(lscde.LSCDEData(x, y, np.ones(N), folds, ci, np.ones(B)), lscde.LSCDEHyper(sg, LAMBDA_GRID),
                  lscde.LSCDEStatic(5, mask_heldout_centres=mask_heldout_centres))
    m1, cv1 = _cv(lscde.LSCDEData(xp, yp, weight, folds_p, cip, kmask), lscde.LSCDEHyper(sg, LAMBDA_GRID),
                  lscde.LSCDEStatic(5, mask_heldout_centres=mask_heldout_centres))
    np.testing.assert_allclose(cv1.scores, cv0.scores, rtol=1e-10, atol=1e-10)
    assert float(m1.sigma) == float(m0.sigma) and float(m1.lam) == float(m0.lam)
    np.testing.assert_allclose(m1.alpha[kreal], m0.alpha, rtol=1e-10, atol=1e-13)
    xq = np.random.default_rng(4).uniform(0, 3, (N, DX))
    np.testing.assert_allclose(_cond_mean(m1, xq), _cond_mean(m0, xq), rtol=1e-10, atol=1e-11)


@pytest.mark.parametrize(("mask_heldout_centres", "score"), [(False, "nll"), (True, "nll"), (False, "squared")])
def test_lscde__fold_size_gathers_the_same_scores(x64, mask_heldout_centres, score):
    """fold_size scores each fold on its own samples, gathered: the same CV as weights over all n, for shuffled
    folds and for padding that sits in arbitrary folds (fold_size = the largest fold, padding included)."""
    x, y, ci = _data(seed=12)
    folds = (np.arange(N) % 5)[np.random.default_rng(5).permutation(N)]
    xp, yp, weight, real, cip, kmask, _ = _pad(x, y, ci, n_extra=13, b_extra=9, seed=6)
    folds_p = np.random.default_rng(7).integers(0, 5, xp.shape[0])
    folds_p[real] = folds
    sg = np.logspace(-0.5, 1.5, 7)
    kw = dict(mask_heldout_centres=mask_heldout_centres, score=score)
    for data in ((x, y, np.ones(N), folds, ci, np.ones(B)), (xp, yp, weight, folds_p, cip, kmask)):
        m0, cv0 = _cv(lscde.LSCDEData(*data), lscde.LSCDEHyper(sg, LAMBDA_GRID), lscde.LSCDEStatic(5, **kw))
        m1, cv1 = _cv(lscde.LSCDEData(*data), lscde.LSCDEHyper(sg, LAMBDA_GRID),
                      lscde.LSCDEStatic(5, fold_size=int(np.bincount(data[3]).max()), **kw))
        np.testing.assert_allclose(cv1.scores, cv0.scores, rtol=1e-12, atol=1e-12)
        assert int(cv1.sigma_index) == int(cv0.sigma_index) and int(cv1.lambda_index) == int(cv0.lambda_index)
        np.testing.assert_array_equal(m1.alpha, m0.alpha)
    assert np.bincount(folds_p).max() > np.bincount(folds).max()  # the padded case has a larger fold


# ---------------------------------------------------------------- centres

_choose = jax.jit(lscde.choose_centres, static_argnums=2)


@pytest.mark.parametrize("n,n_valid,n_kernels", [(50, 30, 20), (50, 30, 40), (10, 7, 16), (12, 12, 12)])
def test_lscde__choose_centres_picks_distinct_valid_samples(n, n_valid, n_kernels):
    rng = np.random.default_rng(n + n_valid + n_kernels)
    weight = np.zeros(n, np.float32)
    weight[rng.choice(n, n_valid, replace=False)] = 1.0
    b = min(n_kernels, n_valid)
    for seed in range(3):
        idx, mask = _choose(jax.random.key(seed), jnp.asarray(weight), n_kernels)
        idx, mask = np.asarray(idx), np.asarray(mask)
        assert idx.shape == (n_kernels,) and mask.shape == (n_kernels,) and idx.dtype == np.int32
        assert mask.sum() == b and set(np.unique(mask)) <= {0.0, 1.0}
        chosen = idx[mask > 0]
        assert len(set(chosen)) == b  # distinct
        assert np.all(weight[idx] > 0)  # valid, padded kernels included (they point at a valid sample)
        if n_kernels >= n_valid:
            assert set(chosen) == set(np.flatnonzero(weight))


def test_lscde__choose_centres_is_uniform():
    weight = jnp.asarray(np.r_[np.ones(10), np.zeros(5)], jnp.float32)
    keys = jax.random.split(jax.random.key(0), 2000)
    idx, _ = jax.jit(jax.vmap(lambda k: lscde.choose_centres(k, weight, 4)))(keys)
    idx = np.asarray(idx)
    counts = np.bincount(idx.ravel(), minlength=15)
    assert counts[10:].sum() == 0
    # each valid sample is a centre with probability 4/10: 800 expected per sample, sd ~22
    assert np.all(np.abs(counts[:10] - 800) < 110), counts
    # the first slot alone is uniform too (not just the set)
    first = np.bincount(idx[:, 0], minlength=10)
    assert np.all(np.abs(first - 200) < 60), first


@pytest.mark.parametrize("n,n_folds,n_kernels,shuffle", [(23, 5, 10, False), (23, 5, 40, False), (23, 4, 10, True)])
def test_lscde__fit_data_is_the_stages_centres_and_folds(n, n_folds, n_kernels, shuffle):
    """The stage's entry: centres from the key among the valid samples, at most n of them; folds by index i mod
    n_folds (permuted by fold_in(key, 1) when shuffled, still balanced); fold_size the largest fold."""
    x, y = jnp.arange(2.0 * n).reshape(n, 2), jnp.arange(1.0 * n).reshape(n, 1)
    key = jax.random.key(3)
    static = lscde.LSCDEStatic(n_folds=n_folds, n_kernels=n_kernels, score="squared")
    weight = jnp.asarray(np.arange(n) < n - 4, jnp.float32)
    for w in (None, weight):
        data, st = lscde.fit_data(key, x, y, w, static, shuffle_folds=shuffle)
        want_w = np.ones(n) if w is None else np.asarray(weight)
        np.testing.assert_array_equal(data.sample_weight, want_w)
        ci, km = lscde.choose_centres(key, jnp.asarray(want_w, jnp.float32), min(n_kernels, n))
        np.testing.assert_array_equal(data.centre_idx, ci)
        np.testing.assert_array_equal(data.kernel_mask, km)
        folds = np.arange(n) % n_folds
        if shuffle:
            folds = folds[np.asarray(jax.random.permutation(jax.random.fold_in(key, 1), n))]
            assert not np.array_equal(folds, np.arange(n) % n_folds)
        np.testing.assert_array_equal(data.fold_ids, folds)
        assert st == dataclasses.replace(static, fold_size=int(np.bincount(folds).max()))
        assert data.x is x and data.y is y


# ---------------------------------------------------------------- degenerate cases


def test_lscde__all_alpha_zero_falls_back_to_nearest_centre():
    rng = np.random.default_rng(12)
    u = rng.uniform(0, 5, (B, DX)).astype(np.float32)
    v = rng.uniform(0, 5, (B, DY)).astype(np.float32)
    mask = np.ones(B, np.float32)
    mask[[2, 5]] = 0.0  # masked kernels are never the fallback
    model = _model(np.zeros(B, np.float32), u, v, np.float32(0.5), kernel_mask=mask)
    xq = np.concatenate([rng.uniform(-1, 6, (N - 2, DX)), u[[2, 5]] + 1e-3]).astype(np.float32)
    w, fb = _weights(model, xq)
    assert np.all(np.isfinite(w)) and np.all(fb)
    d = ((xq[:, None, :] - u[None]) ** 2).sum(-1)
    d[:, [2, 5]] = np.inf
    nearest = d.argmin(1)
    np.testing.assert_array_equal(w, np.eye(B, dtype=np.float32)[nearest])
    np.testing.assert_array_equal(_cond_mean(model, xq), v[nearest])
    ld = _log_density(model, xq, xq[:, :DY])
    assert not np.any(np.isnan(ld)) and np.all(ld == -np.inf)
    # the same centre as the oracle's fallback (with all alpha 0 it takes the nearest centre it is given)
    keep = mask > 0
    ref = lscde_ref.conditional_mean(xq, u[keep], v[keep], np.zeros(B - 2), 0.5)
    np.testing.assert_array_equal(_cond_mean(model, xq), ref.astype(np.float32))
    # gradients through the fallback are finite too (no NaN leaks from the masked softmax)
    g = jax.jit(jax.grad(lambda a: jnp.sum(lscde.conditional_mean(model._replace(alpha=a), xq[0]))))(model.alpha)
    assert np.all(np.isfinite(np.asarray(g)))


def test_lscde__far_query_is_the_limit_of_eq7(x64):
    """Far from every centre the literal formula underflows (0/0) and the oracle falls back to the nearest centre
    with alpha > 0; in log space eq. 7 tends to the same centre without any fallback."""
    x, y, ci = _data(seed=13)
    model = _fit(x, y, np.ones(N), x[ci], y[ci], np.ones(B), 0.3, 0.1)
    alpha = np.asarray(model.alpha)
    xq = np.tile(np.array([[300.0, 280.0, 10.0], [-250.0, 40.0, 0.0]]), (N // 2, 1))
    m_ref, fb_ref = lscde_ref.conditional_mean(xq, x[ci], y[ci], alpha, 0.3, return_fallback=True)
    assert fb_ref.all()
    w, fb = _weights(model, xq)
    assert not fb.any() and np.all(np.isfinite(w))
    np.testing.assert_allclose(_cond_mean(model, xq), m_ref, atol=1e-12)
    assert np.all(np.isfinite(_log_density(model, xq, y)))


# ---------------------------------------------------------------- properties


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), sigma=st.floats(0.1, 3.0), lam=st.floats(1e-3, 10.0))
def test_lscde__properties_density_weights_convex_hull(seed, sigma, lam):
    """Density >= 0 (never NaN), eq. 7 weights >= 0 summing to 1, m(x) in the convex hull of the centres v."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 4, (N, DX)).astype(np.float32)
    y = (x[:, :DY] * rng.normal(1, 0.5) + rng.normal(0, 0.5, (N, DY))).astype(np.float32)
    ci = rng.choice(N, B, replace=False)
    ones_n, ones_b = np.ones(N, np.float32), np.ones(B, np.float32)
    model = _fit(x, y, ones_n, x[ci], y[ci], ones_b, np.float32(sigma), np.float32(lam))
    assert np.all(np.asarray(model.alpha) >= 0)
    xq = rng.uniform(-2, 6, (N, DX)).astype(np.float32)
    yq = rng.uniform(-4, 8, (N, DY)).astype(np.float32)
    p = np.exp(_log_density(model, xq, yq))
    assert np.all(p >= 0) and not np.any(np.isnan(p))
    w, _ = _weights(model, xq)
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-5)
    m = _cond_mean(model, xq)
    v = y[ci]
    tol = 1e-5 * (1 + np.abs(v).max())
    assert np.all(m >= v.min(0) - tol) and np.all(m <= v.max(0) + tol)  # the bounding box of the hull
    # and exactly in the hull: m = w^T v with w a probability vector
    np.testing.assert_allclose(m, w @ v, rtol=1e-5, atol=1e-5)


# ---------------------------------------------------------------- per-dimension widths


_refine = jax.jit(lscde.refine_per_dim, static_argnames=("static",))
WIDTHS = np.array([0.7, 1.9, 0.4, 1.1, 0.5])  # [DX + DY], deliberately unequal


def test_lscde__per_dim_kernels_match_reference(x64):
    """H, h, alpha, log p(y|x) and eq. 7's mean with per-dimension widths against the factorised reference."""
    x, y, ci = _data(seed=11)
    u, v = x[ci], y[ci]
    H, h = _design(x, y, np.ones(N), u, v, np.ones(B), WIDTHS)
    H_ref, h_ref = lscde_ref.design_pd(x, y, u, v, WIDTHS)
    np.testing.assert_allclose(H, H_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(h, h_ref, rtol=1e-12, atol=1e-15)
    model = _fit(x, y, np.ones(N), u, v, np.ones(B), WIDTHS, 0.05)
    alpha_ref = lscde_ref.fit_pd(x, y, u, v, WIDTHS, 0.05)
    assert (alpha_ref > 0).any()
    np.testing.assert_allclose(model.alpha, alpha_ref, rtol=1e-10, atol=1e-13)
    rng = np.random.default_rng(6)
    xq = rng.uniform(0.0, 3.0, (N, DX))
    yq = y + 0.3 * rng.standard_normal((N, DY))
    np.testing.assert_allclose(_log_density(model, xq, yq),
                               np.log(lscde_ref.density_pd(xq, yq, u, v, alpha_ref, WIDTHS)), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(_cond_mean(model, xq), lscde_ref.conditional_mean_pd(xq, u, v, alpha_ref, WIDTHS),
                               rtol=1e-10, atol=1e-11)


def test_lscde__per_dim_density_normalises(x64):
    """int p(y|x) dy = 1 with unequal agent widths (the product normaliser prod_e sqrt(2 pi) sigma_e)."""
    x, y, ci = _data(seed=12, dy=2)
    widths = np.array([0.8, 0.8, 0.8, 0.3, 0.9])
    model = _fit(x, y, np.ones(N), x[ci], y[ci], np.ones(B), widths, 0.05)
    g = np.linspace(-6.0, 6.0, 241)
    yy = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    xq = np.broadcast_to(x[3], (yy.shape[0], DX))
    p = np.exp(_log_density(model, xq, yy))
    np.testing.assert_allclose(p.sum() * (g[1] - g[0]) ** 2, 1.0, rtol=1e-6)


def test_lscde__per_dim_with_equal_widths_equals_shared(x64):
    x, y, ci = _data(seed=13)
    u, v, s = x[ci], y[ci], 0.9
    shared = _fit(x, y, np.ones(N), u, v, np.ones(B), s, 0.05)
    per = _fit(x, y, np.ones(N), u, v, np.ones(B), np.full(DX + DY, s), 0.05)
    np.testing.assert_allclose(per.alpha, shared.alpha, rtol=1e-10, atol=1e-14)
    xq = np.random.default_rng(3).uniform(0.0, 3.0, (N, DX))
    np.testing.assert_allclose(_log_density(per, xq, y), _log_density(shared, xq, y), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(_weights(per, xq)[0], _weights(shared, xq)[0], rtol=1e-10, atol=1e-14)
    # A search whose bounds allow no move keeps the shared optimum: same widths, lambda and alpha.
    folds = np.arange(N) % 5
    sg = np.logspace(-0.5, 1.5, 7)
    m0, cv = _cv(lscde.LSCDEData(x, y, np.ones(N), folds, ci, np.ones(B)), lscde.LSCDEHyper(sg, LAMBDA_GRID[3:4]),
                 lscde.LSCDEStatic(5))
    m1, pd = _refine(lscde.LSCDEData(x, y, np.ones(N), folds, ci, np.ones(B)), cv,
                     lscde.LSCDEHyper(sg, LAMBDA_GRID[3:4]),
                     lscde.LSCDEStatic(n_folds=5, per_dim_scale_range=(1.0, 1.0)))
    np.testing.assert_array_equal(m1.sigma, np.full(DX + DY, float(m0.sigma)))
    assert float(m1.lam) == float(m0.lam) == LAMBDA_GRID[3] and float(pd.score) <= float(pd.shared_score)
    assert not np.any(pd.off)
    np.testing.assert_allclose(m1.alpha, m0.alpha, rtol=1e-10, atol=1e-14)


def test_lscde__per_dim_search_matches_reference(x64):
    """The jitted compass search equals the float64 NumPy loop: scales, lambda, score, alpha and its steps."""
    x, y, ci = _data(seed=20, noise=0.2)
    x = np.concatenate([x[:, :2], 3.0 * np.random.default_rng(0).uniform(0, 3, (N, 1))], axis=1)  # x_3 irrelevant
    folds = np.arange(N) % 5
    sg = np.logspace(-0.5, 1.5, 7)
    _, cv = _cv(lscde.LSCDEData(x, y, np.ones(N), folds, ci, np.ones(B)), lscde.LSCDEHyper(sg, LAMBDA_GRID),
                lscde.LSCDEStatic(5))
    static = lscde.LSCDEStatic(n_folds=5, per_dim_passes=6)
    model, pd = _refine(lscde.LSCDEData(x, y, np.ones(N), folds, ci, np.ones(B)), cv,
                        lscde.LSCDEHyper(sg, LAMBDA_GRID), static)
    ref = lscde_ref.refine_per_dim(x, y, folds, ci, float(sg[int(cv.sigma_index)]), int(cv.lambda_index),
                                   float(cv.scores[cv.sigma_index, cv.lambda_index]), LAMBDA_GRID, 5, 6,
                                   static.per_dim_step, static.per_dim_tol, static.per_dim_scale_range,
                                   min_decrease=lscde.PER_DIM_MIN_DECREASE)
    # The search moved: some width and lambda away from the shared optimum's.
    assert ref["lam"] != float(LAMBDA_GRID[int(cv.lambda_index)]) and np.any(ref["scales"] != 1.0)
    np.testing.assert_allclose(pd.scales, ref["scales"], rtol=1e-12)
    np.testing.assert_allclose(float(model.lam), ref["lam"], rtol=1e-12)
    assert int(pd.steps) == ref["steps"]
    np.testing.assert_allclose(pd.score, ref["score"], rtol=1e-9)
    np.testing.assert_allclose(model.alpha, ref["alpha"], rtol=1e-8, atol=1e-12)
    spread = np.r_[x.std(axis=0), y.std(axis=0)]
    np.testing.assert_array_equal(pd.off, np.asarray(model.sigma) >= 100.0 * spread)
    assert float(pd.score) < float(pd.shared_score)
    # The irrelevant axis ends the widest relative to its spread.
    assert np.argmax(np.asarray(model.sigma)[:DX] / spread[:DX]) == 2


def test_lscde__per_dim_float32_jit_matches_eager():
    """Every candidate row of the per-dimension grid under jit + vmap equals eager evaluation (XLA:CPU once
    miscompiled the literal per-dimension sum; the kernels use scaled coordinates instead)."""
    x, y, ci = _data(seed=15)
    d = lscde._CVData(jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32), jnp.ones(N), jnp.arange(N) % 5,
                      jnp.asarray(ci), jnp.ones(B), lscde.LSCDEStatic(5, fold_size=8))
    cand = np.ones((7, DX + DY), np.float32)
    cand[:, 0] = np.logspace(-1, 2, 7)
    lg = jnp.asarray(LAMBDA_GRID, jnp.float32)
    jitted = jax.jit(lambda c: lscde._grid_scores(d, c, lg))(cand)
    eager = lscde._grid_scores(d, jnp.asarray(cand), lg)
    np.testing.assert_allclose(jitted, eager, rtol=1e-5)


def test_lscde__padded_per_dim_search_equals_unpadded(x64):
    x, y, ci = _data(seed=16)
    xp, yp, weight, real, cip, kmask, kreal = _pad(x, y, ci, n_extra=13, b_extra=9, seed=5)
    folds = np.arange(N) % 5
    folds_p = np.random.default_rng(7).integers(0, 5, xp.shape[0])
    folds_p[real] = folds
    sg = np.logspace(-0.5, 1.5, 7)
    _, cv0 = _cv(lscde.LSCDEData(x, y, np.ones(N), folds, ci, np.ones(B)), lscde.LSCDEHyper(sg, LAMBDA_GRID),
                 lscde.LSCDEStatic(5))
    _, cv1 = _cv(lscde.LSCDEData(xp, yp, weight, folds_p, cip, kmask), lscde.LSCDEHyper(sg, LAMBDA_GRID),
                 lscde.LSCDEStatic(5))
    m0, pd0 = _refine(lscde.LSCDEData(x, y, np.ones(N), folds, ci, np.ones(B)), cv0,
                      lscde.LSCDEHyper(sg, LAMBDA_GRID),
                      lscde.LSCDEStatic(n_folds=5))
    m1, pd1 = _refine(lscde.LSCDEData(xp, yp, weight, folds_p, cip, kmask), cv1,
                      lscde.LSCDEHyper(sg, LAMBDA_GRID),
                      lscde.LSCDEStatic(n_folds=5))
    np.testing.assert_array_equal(pd1.scales, pd0.scales)
    assert float(m1.lam) == float(m0.lam)
    np.testing.assert_allclose(pd1.score, pd0.score, rtol=1e-10)
    np.testing.assert_allclose(m1.alpha[kreal], m0.alpha, rtol=1e-10, atol=1e-13)
    xq = np.random.default_rng(8).uniform(0, 3, (N, DX))
    np.testing.assert_allclose(_cond_mean(m1, xq), _cond_mean(m0, xq), rtol=1e-10, atol=1e-11)
