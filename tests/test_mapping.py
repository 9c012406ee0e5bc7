"""Expert -> agent feature mappings (jaxal/core/mapping.py; docs/design.md 3.1 "Units", 3.2): standardisation, the LSCDE
mapping in both expectation modes, and linear regression."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal.core import features, lscde, mapping, pipeline
from reference import lscde_ref, mdp_ref

N, DX, DY, B = 40, 3, 2, 15
# Sigmas from 0.3 up: below, with every held-out sample also a centre, the CV score of a held-out sample depends on
# the rounding noise (+-1e-30) of its own centre's alpha, which differs between two compilations of the same
# computation (seen: 31.13 vs 30.10 at sigma = 0.03), so exact comparisons there would test XLA's fusion choices.
SIGMA_GRID = np.logspace(-0.5, 1.5, 7)
LAMBDA_GRID = np.logspace(-3, 1, 5)
STATES = mdp_ref.grid_coords((5, 4)).astype(np.float64)


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


_fit_lscde = jax.jit(mapping.fit_lscde_mapping, static_argnames=("static",))
_cond_mean_v = jax.jit(jax.vmap(mapping.lscde_conditional_mean, in_axes=(None, 0)))
_lscde_psi_v = jax.jit(jax.vmap(mapping.lscde_psi, in_axes=(None, None, None, 0, None)), static_argnums=(0, 4))
_lscde_fe = jax.jit(mapping.lscde_feature_expectation, static_argnums=(0, 5))
_fit_linear = jax.jit(mapping.fit_linear)
_linear_fe = jax.jit(mapping.linear_feature_expectation, static_argnums=0)


def _data(seed=0, n=N):
    rng = np.random.default_rng(seed)
    x = rng.uniform(1, 5, (n, DX))
    y = np.clip(x[:, :DY] + rng.normal(0, 0.5, (n, DY)), 1, [5, 4])
    ci = rng.choice(n, B, replace=False)
    return x, y, ci


def _fit(x, y, ci, standardize, weight=None, folds=None):
    n = x.shape[0]
    weight = np.ones(n) if weight is None else weight
    folds = np.arange(n) % 5 if folds is None else folds
    return _fit_lscde(lscde.LSCDEData(x, y, weight, folds, ci, np.ones(ci.size)),
                      lscde.LSCDEHyper(SIGMA_GRID, LAMBDA_GRID),
                      static=lscde.LSCDEStatic(n_folds=5, standardize=standardize))


def _fmap(centres, width=1.0):
    return features.FeatureMap(jnp.asarray(centres), jnp.asarray(width))


# ---------------------------------------------------------------- standardisation


def test_mapping__fit_standardizer_weighted_moments(x64):
    rng = np.random.default_rng(1)
    x = rng.normal(3.0, 2.0, (30, 3))
    x[:, 2] = 7.0  # a constant dimension keeps unit scale
    y = rng.normal(-1.0, 0.1, (30, 2))
    weight = (rng.uniform(size=30) < 0.7).astype(float)
    x_pad = np.where(weight[:, None] > 0, x, 1e6)  # padded samples carry garbage, ignored
    units = mapping.fit_standardizer(x_pad, y, weight, True)
    valid = weight > 0
    np.testing.assert_allclose(units.x_mean, x[valid].mean(0), rtol=1e-12)
    np.testing.assert_allclose(units.x_scale[:2], x[valid, :2].std(0), rtol=1e-10)
    assert float(units.x_scale[2]) == 1.0
    np.testing.assert_allclose(units.y_mean, y[valid].mean(0), rtol=1e-12)
    np.testing.assert_allclose(units.y_scale, y[valid].std(0), rtol=1e-10)
    off = mapping.fit_standardizer(x, y, weight, False)
    np.testing.assert_array_equal(off.x_mean, 0.0)
    np.testing.assert_array_equal(off.x_scale, 1.0)
    np.testing.assert_array_equal(off.y_mean, 0.0)
    np.testing.assert_array_equal(off.y_scale, 1.0)


def test_mapping__unstandardised_mapping_is_plain_lscde(x64):
    x, y, ci = _data()
    lm = _fit(x, y, ci, standardize=False)
    ref = lscde_ref.fit_cv(x, y, np.arange(N) % 5, ci, SIGMA_GRID, LAMBDA_GRID, 5)
    np.testing.assert_allclose(lm.cv.scores, ref["scores"], rtol=1e-10)
    np.testing.assert_allclose(lm.model.alpha, ref["alpha"], rtol=1e-10, atol=1e-13)
    xq = np.random.default_rng(2).uniform(0, 6, (N, DX))
    m, fb = _cond_mean_v(lm, xq)
    assert not np.any(fb)
    np.testing.assert_allclose(m, lscde_ref.conditional_mean(xq, ref["u"], ref["v"], ref["alpha"], ref["sigma"]),
                               rtol=1e-10)


def test_mapping__standardisation_maps_centres_back_and_is_invariant_to_affine_units(x64):
    """With standardize=True, E[y|x] transforms with the units of y (and ignores those of x): the fit is done in
    standardised units, and the centres are mapped back to the original ones."""
    x, y, ci = _data(seed=3)
    xq = np.random.default_rng(4).uniform(1, 5, (N, DX))
    lm = _fit(x, y, ci, standardize=True)
    u = lm.units
    np.testing.assert_allclose(lm.model.v * u.y_scale + u.y_mean, y[ci], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lm.model.u * u.x_scale + u.x_mean, x[ci], rtol=1e-12, atol=1e-12)
    m, _ = _cond_mean_v(lm, xq)
    a_y, c_y = np.array([10.0, 0.01]), np.array([-3.0, 250.0])
    a_x, c_x = np.array([0.2, 7.0, 1.5]), np.array([1.0, -40.0, 0.0])
    lm2 = _fit(x * a_x + c_x, y * a_y + c_y, ci, standardize=True)
    np.testing.assert_allclose(lm2.cv.scores, lm.cv.scores, rtol=1e-9, atol=1e-9)
    assert int(lm2.cv.sigma_index) == int(lm.cv.sigma_index)
    assert int(lm2.cv.lambda_index) == int(lm.cv.lambda_index)
    m2, _ = _cond_mean_v(lm2, xq * a_x + c_x)
    np.testing.assert_allclose(m2, m * a_y + c_y, rtol=1e-9, atol=1e-9 * np.abs(c_y).max())
    # without standardising, the same change of units is not a no-op (the sigma grid means something else)
    lm3 = _fit(x, y * a_y + c_y, ci, standardize=False)
    m3, _ = _cond_mean_v(lm3, xq)
    assert not np.allclose(m3, m * a_y + c_y, rtol=1e-3)


# ---------------------------------------------------------------- psi_hat under the LSCDE mapping


def test_mapping__lscde_psi_modes(x64):
    x, y, ci = _data(seed=5)
    lm = _fit(x, y, ci, standardize=True)
    xq = np.random.default_rng(6).uniform(1, 5, (N, DX))
    m, _ = _cond_mean_v(lm, xq)
    fmap = _fmap(STATES)
    # mean mode: psi(m(x)), onehot at the nearest state
    mean_psi, fb = _lscde_psi_v("onehot", fmap, lm, xq, "mean")
    assert not np.any(fb)
    nearest = ((np.asarray(m)[:, None, :] - STATES[None]) ** 2).sum(-1).argmin(1)
    np.testing.assert_array_equal(mean_psi, np.eye(20)[nearest])
    # identity: the density mode is eq. 7 itself
    id_mean, _ = _lscde_psi_v("identity", fmap, lm, xq, "mean")
    id_dens, _ = _lscde_psi_v("identity", fmap, lm, xq, "density")
    # Both against the literal eq. 7 of the reference, in standardised units and mapped back (not against m,
    # which shares the kernel's weights: weights that ignored alpha would agree with themselves).
    u = lm.units
    m_ref = lscde_ref.conditional_mean((xq - u.x_mean) / u.x_scale, lm.model.u, lm.model.v,
                                       np.asarray(lm.model.alpha), float(lm.model.sigma))
    m_ref = m_ref * np.asarray(u.y_scale) + np.asarray(u.y_mean)
    np.testing.assert_allclose(m, m_ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(id_mean, m_ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(id_dens, m_ref, rtol=1e-10, atol=1e-10)
    # onehot density: the LSCDE density at each state normalised over the states, which is the same in standardised
    # units (the Jacobian of the units change is one constant, cancelled by the normalisation)
    dens, fb = _lscde_psi_v("onehot", fmap, lm, xq, "density")
    assert not np.any(fb)
    u = lm.units
    ref = lscde_ref.density_over_states(
        (xq - u.x_mean) / u.x_scale, lm.model.u, lm.model.v, np.asarray(lm.model.alpha), float(lm.model.sigma),
        (STATES - u.y_mean) / u.y_scale,
    )
    np.testing.assert_allclose(dens, ref, rtol=1e-9, atol=1e-13)
    with pytest.raises(ValueError):
        mapping.lscde_psi("onehot", fmap, lm, xq[0], "median")


def test_mapping__lscde_feature_expectation_matches_numpy_loop(x64):
    x, y, ci = _data(seed=7)
    lm = _fit(x, y, ci, standardize=False)
    demos = np.random.default_rng(8).uniform(1, 5, (3, 6, DX))
    gamma = 0.9
    fmap = _fmap(STATES, 0.8)
    alpha, uu, vv, sigma = np.asarray(lm.model.alpha), lm.model.u, lm.model.v, float(lm.model.sigma)
    for kind, mode in (("onehot", "mean"), ("onehot", "density"), ("rbf", "density"), ("identity", "mean")):
        f, n_fb = _lscde_fe(kind, fmap, lm, demos, gamma, mode)
        assert int(n_fb) == 0
        expect = 0.0
        for mm in range(3):
            for t in range(6):
                xi = demos[mm, t][None]
                mx = lscde_ref.conditional_mean(xi, uu, vv, alpha, sigma)[0]
                if kind == "identity":
                    psi = mx
                elif mode == "mean":  # onehot at the state nearest to m(x)
                    psi = np.eye(20)[((mx - STATES) ** 2).sum(1).argmin()]
                elif kind == "onehot":
                    psi = lscde_ref.density_over_states(xi[0], uu, vv, alpha, sigma, STATES)
                else:  # rbf: E psi under p(y|x) by the closed form of a Gaussian-Gaussian product
                    wj = lscde_ref.kernel(xi, uu, sigma)[0] * alpha
                    wj = wj / wj.sum()
                    s2 = 0.8**2 + sigma**2
                    d2 = ((np.asarray(vv)[:, None, :] - STATES[None]) ** 2).sum(-1)
                    psi = (0.8**2 / s2) * (wj @ np.exp(-d2 / (2 * s2)))
                expect = expect + gamma**t * psi
        np.testing.assert_allclose(f, expect / 3, rtol=1e-10, atol=1e-12, err_msg=f"{kind} {mode}")


def test_mapping__fallbacks_are_counted_not_nan():
    """All alpha 0 (or a density that underflows at every state) falls back to the nearest centre, counted."""
    rng = np.random.default_rng(9)
    u = rng.uniform(1, 5, (B, DX)).astype(np.float32)
    v = np.round(rng.uniform(1, 4, (B, DY))).astype(np.float32) + 0.5  # between states
    units = mapping.fit_standardizer(u, v, np.ones(B, np.float32), False)
    empty = lscde.LSCDEModel(jnp.zeros(B), jnp.asarray(u), jnp.asarray(v), jnp.ones(B), jnp.float32(0.5),
                             jnp.float32(0.1))
    cv = lscde.CVResult(jnp.zeros((1, 1)), jnp.int32(0), jnp.int32(0), jnp.bool_(True), jnp.bool_(True))
    demos = rng.uniform(1, 5, (2, 5, DX)).astype(np.float32)
    fmap = _fmap(STATES.astype(np.float32))
    for mode in ("mean", "density"):
        f, n_fb = _lscde_fe("onehot", fmap, mapping.LSCDEMapping(empty, cv, units), demos, np.float32(0.9), mode)
        assert int(n_fb) == 10 and np.all(np.isfinite(f))
        np.testing.assert_allclose(f.sum(), 2 * (1 - 0.9**5) / (1 - 0.9) / 2, rtol=1e-5)
    # alpha > 0 but a tiny sigma: the onehot density underflows at every state -> the mean mode's state, counted
    tiny = mapping.LSCDEMapping(empty._replace(alpha=jnp.ones(B), sigma=jnp.float32(0.01)), cv, units)
    dens, n_fb = _lscde_fe("onehot", fmap, tiny, demos, np.float32(0.9), "density")
    mean, n_fb_mean = _lscde_fe("onehot", fmap, tiny, demos, np.float32(0.9), "mean")
    assert int(n_fb) == 10 and int(n_fb_mean) == 0
    np.testing.assert_allclose(dens, mean, rtol=1e-6)


# ---------------------------------------------------------------- linear regression


def test_mapping__fit_linear_recovers_an_exact_linear_map(x64):
    rng = np.random.default_rng(10)
    A = rng.normal(size=(DY, DX))
    b = rng.normal(size=DY)
    x = rng.uniform(-3, 3, (N, DX))
    y = x @ A.T + b
    weight = np.ones(N)
    weight[::4] = 0.0
    y_pad = np.where(weight[:, None] > 0, y, 1e3)  # padded samples are garbage with weight 0
    lin = _fit_linear(x, y_pad, weight)
    np.testing.assert_allclose(lin.A, A, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(lin.b, b, rtol=1e-10, atol=1e-10)
    with jax.enable_x64(False):
        lin32 = _fit_linear(x.astype(np.float32), y_pad.astype(np.float32), weight.astype(np.float32))
    np.testing.assert_allclose(lin32.A, A, atol=2e-3)
    np.testing.assert_allclose(lin32.b, b, atol=2e-3)
    # degenerate samples (all identical) still give a finite map that reproduces them
    same = _fit_linear(np.ones((N, DX)), np.full((N, DY), 2.0), np.ones(N))
    assert np.all(np.isfinite(same.A)) and np.all(np.isfinite(same.b))
    np.testing.assert_allclose(same.A @ np.ones(DX) + same.b, 2.0, rtol=1e-10)


def test_mapping__linear_feature_expectation_matches_numpy_loop(x64):
    rng = np.random.default_rng(11)
    lin = mapping.LinearMapping(jnp.asarray(rng.normal(0, 0.5, (DY, DX))), jnp.asarray([1.0, 0.5]))
    demos = rng.uniform(1, 5, (3, 6, DX))
    gamma = 0.8
    fmap = _fmap(STATES, 0.7)
    for kind in ("onehot", "rbf", "identity"):
        f = _linear_fe(kind, fmap, lin, demos, gamma)
        expect = 0.0
        for mm in range(3):
            for t in range(6):
                yy = np.asarray(lin.A) @ demos[mm, t] + np.asarray(lin.b)
                if kind == "identity":
                    psi = yy
                elif kind == "onehot":
                    psi = np.eye(20)[((yy - STATES) ** 2).sum(1).argmin()]
                else:
                    psi = np.exp(-((yy - STATES) ** 2).sum(1) / (2 * 0.7**2))
                expect = expect + gamma**t * psi
        np.testing.assert_allclose(f, expect / 3, rtol=1e-12, atol=1e-14, err_msg=kind)


def test_mapping__per_dim_mapping_in_both_modes(x64):
    """bandwidth='per_dim' (standardised units): eq. 7's mean and the onehot density mode with per-dimension widths
    against the float64 reference (the density of each state, normalised over the states, with each agent
    dimension's own width)."""
    x, y, ci = _data(seed=7)
    fit = jax.jit(pipeline.fit_prepared, static_argnames=("static", "per_dim"))
    lm = fit(lscde.LSCDEData(x, y, np.ones(N), np.arange(N) % 5, ci, np.ones(B)),
             lscde.LSCDEHyper(SIGMA_GRID, LAMBDA_GRID),
             static=lscde.LSCDEStatic(n_folds=5, standardize=True), per_dim=True).per_dim
    widths = np.asarray(lm.model.sigma)
    assert widths.shape == (DX + DY,) and lm.per_dim is not None
    u = lm.units
    xq = np.random.default_rng(8).uniform(1, 5, (N, DX))
    xs, ss = (xq - u.x_mean) / u.x_scale, (STATES - u.y_mean) / u.y_scale
    alpha = np.asarray(lm.model.alpha)
    w = lscde_ref.kernel_pd(xs, lm.model.u, widths[:DX]) * alpha[None, :]  # [N, b] unnormalised eq. 7 weights
    v_orig = np.asarray(lm.model.v) * u.y_scale + u.y_mean
    m, fb = _cond_mean_v(lm, xq)
    assert not np.any(fb)
    np.testing.assert_allclose(m, (w @ v_orig) / w.sum(1, keepdims=True), rtol=1e-10)
    fmap = _fmap(STATES)
    dens, _ = _lscde_psi_v("onehot", fmap, lm, xq, "density")
    q = w @ lscde_ref.kernel_pd(ss, lm.model.v, widths[DX:]).T
    np.testing.assert_allclose(dens, q / q.sum(1, keepdims=True), rtol=1e-9, atol=1e-13)
