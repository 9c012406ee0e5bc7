"""Reward feature maps psi and their expectation under the LSCDE model (jaxal/core/features.py; docs/design.md 3.2):
closed forms against numerical integration and the float64 oracle reference/lscde_ref.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal.core import features, lscde
from reference import lscde_ref, mdp_ref


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


_psi = jax.jit(jax.vmap(features.psi, in_axes=(None, None, 0)), static_argnums=0)
_expected = jax.jit(features.expected_psi_gaussian_mixture, static_argnums=0)
_expected_v = jax.jit(jax.vmap(features.expected_psi_gaussian_mixture, in_axes=(None, None, 0, None, None)),
                      static_argnums=0)
_weights_v = jax.jit(jax.vmap(lscde.mixture_weights, in_axes=(None, 0)))
_cond_mean_v = jax.jit(jax.vmap(lscde.conditional_mean, in_axes=(None, 0)))
_fit = jax.jit(lscde.fit)

STATES = mdp_ref.grid_coords((5, 4)).astype(np.float64)  # [20, 2] agent states' features, 1-based


def _fmap(centres, width=1.0):
    return features.FeatureMap(jnp.asarray(centres), jnp.asarray(width))


# ---------------------------------------------------------------- psi


def test_features__psi_identity_onehot_rbf():
    rng = np.random.default_rng(0)
    y = rng.uniform(0, 6, (30, 2)).astype(np.float32)
    states = STATES.astype(np.float32)
    np.testing.assert_array_equal(_psi("identity", _fmap(states), y), y)
    onehot = np.asarray(_psi("onehot", _fmap(states), y))
    nearest = ((y[:, None, :] - states[None]) ** 2).sum(-1).argmin(1)
    np.testing.assert_array_equal(onehot, np.eye(20, dtype=np.float32)[nearest])
    # a state's own features give its own indicator
    np.testing.assert_array_equal(_psi("onehot", _fmap(states), states), np.eye(20, dtype=np.float32))
    for width in (np.float32(0.7), np.array([0.5, 1.3], np.float32)):
        expect = np.exp(-0.5 * (((y[:, None, :] - states[None]) / width) ** 2).sum(-1))
        np.testing.assert_allclose(_psi("rbf", _fmap(states, width), y), expect, rtol=1e-5, atol=1e-7)
    assert features.n_features("identity", _fmap(states), 2) == 2
    assert features.n_features("onehot", _fmap(states), 2) == 20
    assert features.n_features("rbf", _fmap(states), 2) == 20
    with pytest.raises(ValueError):
        features.psi("poly", _fmap(states), y[0])
    with pytest.raises(ValueError):
        features.expected_psi_gaussian_mixture("poly", _fmap(states), jnp.ones(1), jnp.ones((1, 2)), 1.0)


# ---------------------------------------------------------------- expected psi under a Gaussian mixture


def _mixture(seed=1, b=4):
    rng = np.random.default_rng(seed)
    w = rng.dirichlet(np.ones(b))
    v = rng.uniform(0.5, 3.5, (b, 2))
    return w, v


def _mixture_density(yy, w, v, sigma):
    sigma = np.broadcast_to(np.asarray(sigma, np.float64), (2,))
    z = (yy[:, None, :] - v[None]) / sigma
    comp = np.exp(-0.5 * (z**2).sum(-1)) / (2 * np.pi * np.prod(sigma))
    return comp @ w


@pytest.mark.parametrize(
    "sigma,width",
    [
        (0.4, 0.5),
        (np.array([0.3, 0.6]), 0.8),
        (0.5, np.array([0.4, 0.9])),
        (np.array([0.7, 0.2]), np.array([0.3, 0.6])),
    ],
)
def test_features__rbf_expectation_matches_numerical_integral(x64, sigma, width):
    """sum_j w_j prod_d (s_d^2/(s_d^2+sigma_d^2))^(1/2) exp(-sum_d (v_jd-c_d)^2 / 2(s_d^2+sigma_d^2)) = int psi p dy."""
    w, v = _mixture()
    centres = np.array([[1.0, 1.0], [2.0, 3.0], [3.5, 0.5], [0.0, 4.0], [2.2, 2.2]])
    fmap = _fmap(centres, width)
    closed = np.asarray(_expected("rbf", fmap, w, v, sigma))
    g = np.linspace(-3.5, 7.5, 551)
    yy = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    p = _mixture_density(yy, w, v, sigma)
    psi = np.exp(-0.5 * (((yy[:, None, :] - centres[None]) / width) ** 2).sum(-1))
    numeric = (p[:, None] * psi).sum(0) * (g[1] - g[0]) ** 2
    np.testing.assert_allclose(p.sum() * (g[1] - g[0]) ** 2, 1.0, atol=1e-9)  # the grid holds the mixture
    np.testing.assert_allclose(closed, numeric, rtol=1e-8, atol=1e-10)


def test_features__rbf_expectation_matches_monte_carlo():
    w, v = _mixture(seed=2, b=3)
    sigma, width = 0.6, 0.7
    centres = np.array([[1.0, 2.0], [3.0, 1.0], [2.0, 2.0]])
    closed = np.asarray(_expected("rbf", _fmap(centres.astype(np.float32), np.float32(width)),
                                  w.astype(np.float32), v.astype(np.float32), np.float32(sigma)))
    rng = np.random.default_rng(3)
    comp = rng.choice(3, size=200_000, p=w)
    ys = v[comp] + sigma * rng.standard_normal((200_000, 2))
    psi = np.exp(-0.5 * (((ys[:, None, :] - centres[None]) / width) ** 2).sum(-1))
    se = psi.std(0) / np.sqrt(len(ys))
    assert np.all(np.abs(closed - psi.mean(0)) < 5 * se + 1e-6), (closed, psi.mean(0), se)


def test_features__onehot_density_matches_reference_density_over_states(x64):
    rng = np.random.default_rng(4)
    x = rng.uniform(1, 5, (50, 3))
    y = np.clip(np.round(x[:, :2] + rng.normal(0, 0.7, (50, 2))), 1, [5, 4])
    ci = rng.choice(50, 20, replace=False)
    u, v = x[ci], y[ci]
    model = _fit(x, y, np.ones(50), u, v, np.ones(20), 0.8, 0.1)
    xq = rng.uniform(0, 6, (25, 3))
    w, fb = _weights_v(model, xq)
    assert not np.any(fb)
    dens = np.asarray(_expected_v("onehot", _fmap(STATES), w, v, 0.8))
    ref = lscde_ref.density_over_states(xq, u, v, np.asarray(model.alpha), 0.8, STATES)
    np.testing.assert_allclose(dens, ref, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(dens.sum(1), 1.0, rtol=1e-12)


def test_features__onehot_density_underflow_returns_zeros():
    w = np.array([0.5, 0.5], np.float32)
    v = np.array([[2.5, 2.5], [3.5, 1.5]], np.float32)  # between states: every state is >= 0.7 away
    out = np.asarray(_expected("onehot", _fmap(STATES.astype(np.float32)), w, v, np.float32(0.01)))
    assert np.all(out == 0.0) and not np.any(np.isnan(out))


def test_features__identity_density_equals_eq7_mean(x64):
    rng = np.random.default_rng(5)
    x = rng.uniform(0, 3, (40, 2))
    y = x @ rng.normal(size=(2, 3)) + 0.2 * rng.standard_normal((40, 3))
    model = _fit(x, y, np.ones(40), x[:12], y[:12], np.ones(12), 0.6, 0.05)
    xq = rng.uniform(0, 3, (15, 2))
    w, _ = _weights_v(model, xq)
    dens = _expected_v("identity", _fmap(np.zeros((1, 3))), w, model.v, model.sigma)
    # Against the literal eq. 7 of the reference (weights alpha_j k(x, u_j) / sum_k alpha_k k(x, u_k)), not against
    # w @ v of the same weights: a kernel that dropped alpha from the weights would agree with itself.
    alpha = np.asarray(model.alpha)
    assert np.ptp(alpha[alpha > 0]) > 0.1 * alpha.max()  # unequal alphas, so dropping them shows
    ref = lscde_ref.conditional_mean(xq, np.asarray(model.u), np.asarray(model.v), alpha, float(model.sigma))
    np.testing.assert_allclose(dens, ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(_cond_mean_v(model, xq), ref, rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------- discounted feature counts


def test_features__feature_expectation_and_discounted_sum_match_numpy_loop(x64):
    rng = np.random.default_rng(6)
    psi_demos = rng.normal(size=(4, 9, 5))
    gamma = 0.93
    expect = np.zeros(5)
    for m in range(4):
        for t in range(9):
            expect += gamma**t * psi_demos[m, t]
    np.testing.assert_allclose(jax.jit(features.feature_expectation)(psi_demos, gamma), expect / 4, rtol=1e-13)
    ds = jax.jit(jax.vmap(features.discounted_sum, in_axes=(0, None)))(psi_demos, gamma)
    np.testing.assert_allclose(
        ds, [sum(gamma**t * psi_demos[m, t] for t in range(9)) for m in range(4)], rtol=1e-13
    )
    # float32, another gamma
    fe = jax.jit(features.feature_expectation)
    np.testing.assert_allclose(fe(psi_demos.astype(np.float32), np.float32(0.5)),
                               np.einsum("t,mtk->k", 0.5 ** np.arange(9), psi_demos) / 4, rtol=1e-5, atol=1e-6)
