"""Property tests (hypothesis) of the kernels, over random data and over the whole allowed range of sigma.

Not repeated here (see tests/test_lscde.py, test_mdp.py, test_reirl.py, test_features.py): the density >= 0 and the
convex-hull property for sigma in [0.1, 3], value-iteration monotonicity on a 4 x 4 grid, the dual's increase on one
fixed problem, and the identity density = eq. 7 of ``expected_psi_gaussian_mixture`` on one fit. Each function below
is jitted once at module level with fixed shapes, so the examples share one compile.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxal.core import features, lscde, mapping, mdp, reirl
from reference import lscde_ref, reirl_ref

N, DX, B = 30, 2, 12
SETTINGS = settings(max_examples=8, deadline=None, derandomize=True)
seeds = st.integers(0, 2**31 - 1)


def _pairs(seed: int, dy: int):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, 4.0, (N, DX))
    y = np.tanh(x[:, :1] - 2.0) * rng.uniform(0.5, 2.0) + rng.normal(0.0, 0.3, (N, dy))
    return x.astype(np.float32), y.astype(np.float32), rng.choice(N, B, replace=False)


@jax.jit
def _fit(x, y, ci, sigma, lam):
    return lscde.fit(x, y, jnp.ones(N), x[ci], y[ci], jnp.ones(B), sigma, lam)


@jax.jit
def _integral_1d(model, xq, y_grid):
    """int p(y|x) dy by the trapezoid rule on y_grid, and whether the model has mass near x."""
    p = jax.vmap(lambda yv: lscde.density(model, xq, yv[None]))(y_grid)
    has_mass = jnp.isfinite(jax.nn.logsumexp(jnp.where(model.alpha > 0, jnp.log(model.alpha), -jnp.inf)
                                             - jnp.sum((xq - model.u) ** 2, -1) / (2 * model.sigma**2)))
    return jnp.trapezoid(p, y_grid), jnp.min(p), has_mass


@SETTINGS
@given(seed=seeds, log_sigma=st.floats(-0.7, 0.5), log_lam=st.floats(-3.0, 1.0))
def test_properties__lscde_density_is_non_negative_and_its_normaliser_integrates_to_one(seed, log_sigma, log_lam):
    """Z(x) = (sqrt(2 pi) sigma)^dy sum_l alpha_l k(x, u_l) makes int p(y|x) dy = 1 wherever the model has mass."""
    x, y, ci = _pairs(seed, 1)
    sigma, lam = np.float32(10.0**log_sigma), np.float32(10.0**log_lam)
    model = _fit(x, y, ci, sigma, lam)
    v = np.asarray(model.v)[:, 0]
    y_grid = jnp.linspace(v.min() - 10 * sigma, v.max() + 10 * sigma, 4001, dtype=jnp.float32)
    rng = np.random.default_rng(seed + 1)
    for xq in rng.uniform(-1.0, 5.0, (4, DX)).astype(np.float32):
        total, p_min, has_mass = _integral_1d(model, jnp.asarray(xq), y_grid)
        assert float(p_min) >= 0.0
        if bool(has_mass):
            np.testing.assert_allclose(float(total), 1.0, rtol=2e-3)
        else:
            assert float(total) == 0.0  # no mass near x: p = 0, never NaN (the mapping then falls back)


@jax.jit
def _weights_and_mean(model, xq):
    w, fb = jax.vmap(lambda q: lscde.mixture_weights(model, q))(xq)
    return w, fb, jax.vmap(lambda q: lscde.conditional_mean(model, q))(xq)


@SETTINGS
@given(seed=seeds, log_sigma=st.floats(-6.0, 6.0), n_zero=st.integers(0, B))
def test_properties__eq7_weights_sum_to_one_and_the_mean_is_in_the_hull_over_the_whole_sigma_range(
    seed, log_sigma, n_zero
):
    """For every sigma the config allows (1e-6..1e6) and any number of zero alphas (n_zero = B: all zero, the
    nearest-centre fallback): w >= 0, sum w = 1, m(x) = w^T v lies in the convex hull of the centres."""
    x, y, ci = _pairs(seed, 2)
    rng = np.random.default_rng(seed)
    alpha = rng.uniform(0.0, 2.0, B).astype(np.float32)
    alpha[rng.permutation(B)[:n_zero]] = 0.0
    model = lscde.LSCDEModel(jnp.asarray(alpha), jnp.asarray(x[ci]), jnp.asarray(y[ci]), jnp.ones(B),
                             jnp.float32(10.0**log_sigma), jnp.float32(0.1))
    xq = jnp.asarray(rng.uniform(-50.0, 50.0, (16, DX)), jnp.float32)
    w, fb, m = (np.asarray(a) for a in _weights_and_mean(model, xq))
    assert np.all(np.isfinite(w)) and np.all(w >= 0)
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-5)
    # The weights themselves: alpha_j k(x, u_j) / sum_k alpha_k k(x, u_k), in float64 log space so that the
    # formula has its limit (the nearest centre with alpha > 0) where every kernel underflows; with all alpha 0,
    # the nearest centre (the engine's fallback). Any softmax would pass the checks above, not this one.
    u64, xq64 = x[ci].astype(np.float64), np.asarray(xq, np.float64)
    d2 = ((xq64[:, None, :] - u64[None]) ** 2).sum(-1)
    if n_zero < B:
        with np.errstate(divide="ignore"):
            logw = np.log(alpha.astype(np.float64))[None, :] - d2 / (2.0 * (10.0**log_sigma) ** 2)
        w_ref = np.exp(logw - logw.max(1, keepdims=True))
        w_ref /= w_ref.sum(1, keepdims=True)
    else:
        w_ref = np.eye(B)[np.argmin(d2, axis=1)]
    np.testing.assert_allclose(w, w_ref, atol=1e-4)
    assert bool(np.all(fb)) == (n_zero == B) and not (n_zero < B and np.any(fb))
    if n_zero < B:
        assert np.all(w[:, alpha == 0] == 0)
    v = y[ci]
    tol = 1e-5 * (1 + np.abs(v).max())
    assert np.all(m >= v.min(0) - tol) and np.all(m <= v.max(0) + tol)
    np.testing.assert_allclose(m, w @ v, rtol=1e-5, atol=tol)


_vi = jax.jit(mdp.value_iteration, static_argnums=3)
S, A, SWEEPS = 12, 4, 80


@SETTINGS
@given(seed=seeds, gamma=st.floats(0.0, 0.99), scale=st.floats(0.01, 100.0))
def test_properties__value_iteration_is_monotone_in_the_reward_and_bounded(seed, gamma, scale):
    """On random deterministic MDPs: r1 <= r2 -> V1 <= V2, and min R S_n <= V <= max R S_n with
    S_n = (1 - gamma^n) / (1 - gamma) <= 1 / (1 - gamma), so V <= max R / (1 - gamma) when max R >= 0."""
    rng = np.random.default_rng(seed)
    next_state = jnp.asarray(rng.integers(0, S, (S, A)), jnp.int32)
    g = np.float32(gamma)
    r1 = (scale * rng.normal(size=S)).astype(np.float32)
    r2 = r1 + (scale * rng.uniform(0, 1, S) * (rng.uniform(size=S) < 0.5)).astype(np.float32)
    V1, _ = _vi(next_state, jnp.asarray(r1), g, SWEEPS)
    V2, _ = _vi(next_state, jnp.asarray(r2), g, SWEEPS)
    V1, V2 = np.asarray(V1, np.float64), np.asarray(V2, np.float64)
    tol = 1e-5 * scale / (1 - gamma)
    assert np.all(V2 >= V1 - tol)
    s_n = (1 - float(g) ** SWEEPS) / (1 - float(g))
    assert np.all(V1 <= r1.max() * s_n + tol) and np.all(V1 >= r1.min() * s_n - tol)
    if r1.max() >= 0:
        assert np.all(V1 <= r1.max() / (1 - float(g)) + tol)


NS, K = 40, 6
_reirl_x64 = jax.jit(reirl.reirl, static_argnames=("static",))


@SETTINGS
@given(seed=seeds, eps=st.floats(0.0, 0.3), spread=st.floats(0.1, 3.0), outside=st.booleans())
def test_properties__reirl_dual_does_not_decrease_for_a_small_enough_step(seed, eps, spread, outside):
    """With a fixed step t <= 1/L (max_backtracks = 0; L bounds the curvature of logsumexp(F theta), here
    max_i |F_i|^2), proximal gradient ascent never decreases g = s(theta) - eps |theta|_1, bounded dual or not."""
    rng = np.random.default_rng(seed)
    F = spread * rng.uniform(0.0, 1.0, (NS, K))
    f_hat = F.mean(0) + (3.0 if outside else 0.2) * spread * rng.normal(size=K)
    t = 1.0 / np.max(np.sum(F**2, axis=1))
    with jax.enable_x64(True):
        duals = [reirl_ref.dual(np.zeros(K), f_hat, F, eps)]
        for n_iters in (2, 20):  # theta_half gives iterates 1 and 10 too
            res = _reirl_x64(jnp.asarray(f_hat), jnp.asarray(F), reirl.REIRLHyper(jnp.float64(eps), jnp.float64(t)),
                             reirl.REIRLStatic(n_iters, 0))
            duals += [reirl_ref.dual(np.asarray(res.theta_half), f_hat, F, eps),
                      reirl_ref.dual(np.asarray(res.theta), f_hat, F, eps)]
    # duals of the iterates 0, 1, 2, 10, 20, in that order
    assert np.all(np.diff(duals) >= -1e-10 * (1 + np.abs(duals).max())), duals


@jax.jit
def _both_modes(model, units, demos, gamma):
    fmap = features.FeatureMap(jnp.zeros((1, 2)), jnp.asarray(1.0))
    mp = mapping.LSCDEMapping(model, lscde.CVResult(jnp.zeros((1, 1)), 0, 0, False, False), units)
    mean, fb_mean = mapping.lscde_feature_expectation("identity", fmap, mp, demos, gamma, "mean")
    dens, fb_dens = mapping.lscde_feature_expectation("identity", fmap, mp, demos, gamma, "density")
    return mean, dens, fb_mean, fb_dens


@SETTINGS
@given(seed=seeds, log_sigma=st.floats(-1.0, 1.0), standardize=st.booleans(), gamma=st.floats(0.5, 0.99))
def test_properties__identity_features_give_the_same_expectation_in_density_and_mean_modes(
    seed, log_sigma, standardize, gamma
):
    """E_{p(y|x)}[y] is eq. 7's m(x), so for psi(y) = y the two modes of f_hat coincide, standardised or not."""
    x, y, ci = _pairs(seed, 2)
    y = y * np.float32([1.0, 40.0])  # unequal units, so standardising matters
    units = mapping.fit_standardizer(jnp.asarray(x), jnp.asarray(y), jnp.ones(N), standardize)
    xs, ys = (x - units.x_mean) / units.x_scale, (y - units.y_mean) / units.y_scale
    model = _fit(xs, ys, ci, np.float32(10.0**log_sigma), np.float32(0.1))
    demos = jnp.asarray(np.random.default_rng(seed).uniform(0.0, 4.0, (3, 7, DX)), jnp.float32)
    mean, dens, fb_mean, fb_dens = _both_modes(model, units, demos, np.float32(gamma))
    scale = float(np.abs(np.asarray(mean)).max()) + 1.0
    np.testing.assert_allclose(np.asarray(dens), np.asarray(mean), atol=2e-5 * scale)
    assert int(fb_mean) == int(fb_dens)
    # And both are eq. 7's f_hat by the reference's literal formula (not only equal to each other).
    flat = (np.asarray(demos, np.float64).reshape(-1, DX) - np.asarray(units.x_mean)) / np.asarray(units.x_scale)
    m_ref = lscde_ref.conditional_mean(flat, np.asarray(model.u, np.float64), np.asarray(model.v, np.float64),
                                       np.asarray(model.alpha, np.float64), float(model.sigma))
    m_ref = (m_ref * np.asarray(units.y_scale) + np.asarray(units.y_mean)).reshape(3, 7, -1)
    f_ref = np.einsum("t,mtk->k", float(np.float32(gamma)) ** np.arange(7), m_ref) / 3
    np.testing.assert_allclose(np.asarray(mean), f_ref, atol=2e-4 * scale)
