"""The stages of Algorithm 1 (jaxal/core/pipeline.py), the one set of defaults, and the shared tabular module."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxal
from jaxal import config
from jaxal.core import defaults, features, lscde, mapping, mdp, pipeline, reirl
from jaxal.core import tabular as core_tabular
from jaxal.domains import tabular

N, B, DX, DY = 30, 12, 3, 2


@pytest.fixture(scope="module")
def fitted():
    rng = np.random.default_rng(0)
    y = rng.integers(1, 5, (N, DY)).astype(np.float32)
    x = np.concatenate([y, rng.integers(1, 5, (N, DX - DY))], 1).astype(np.float32)
    w = jnp.ones(N)
    ci, km = lscde.choose_centres(jax.random.key(1), w, B)
    hyper = lscde.LSCDEHyper(jnp.asarray([0.5, 1.0, 2.0]), jnp.asarray([0.01, 0.1]))
    static = lscde.LSCDEStatic(n_folds=3, fold_size=N // 3, n_kernels=B)
    # the stage's own entry: centres from the key, folds by index, fold_size set by the stage
    fit = jax.jit(pipeline.fit_mappings, static_argnames=("static", "per_dim"))
    maps = fit(jax.random.key(1), x, y, w, hyper, static=lscde.LSCDEStatic(n_folds=3, n_kernels=B), per_dim=True)
    states = np.stack(np.meshgrid(np.arange(1, 5), np.arange(1, 5), indexing="ij"), -1).reshape(-1, 2)
    feats = features.Features("onehot", jnp.asarray(states, jnp.float32), jnp.ones(()))
    demos = jnp.asarray(x[:8].reshape(2, 4, DX))
    return maps, feats, demos, (x, y, w, ci, km, hyper, static)


def test_pipeline__fit_mappings_is_the_shared_fit_and_its_refinement(fitted):
    maps, _, _, (x, y, w, ci, km, hyper, static) = fitted
    folds = jnp.arange(N) % 3
    data = lscde.LSCDEData(x, y, w, folds, ci, km)
    shared = jax.jit(mapping.fit_lscde_mapping, static_argnums=2)(data, hyper, static)
    np.testing.assert_array_equal(maps.shared.model.alpha, shared.model.alpha)
    np.testing.assert_array_equal(maps.shared.cv.scores, shared.cv.scores)  # the same folds and centres
    refined = jax.jit(mapping.refine_per_dim, static_argnums=3)(shared, data, hyper, static)
    np.testing.assert_array_equal(maps.per_dim.model.sigma, refined.model.sigma)
    np.testing.assert_array_equal(maps.per_dim.model.alpha, refined.model.alpha)
    assert maps.per_dim.sigma.shape == (DX + DY,) and maps.shared.sigma.shape == ()
    np.testing.assert_array_equal(maps.linear.A, mapping.fit_linear(x, y, w).A)


def test_pipeline__each_method_takes_its_mapping_and_mode(fitted):
    maps, feats, demos, _ = fitted
    gamma = jnp.float32(0.9)
    base = pipeline.Baselines(jnp.full(16, 1.0), jnp.full(16, 2.0))

    def f_of(method, expectation="mean", bandwidth="shared"):
        f, fb = pipeline.method_feature_expectation(method, maps, feats, demos, gamma, base, expectation, bandwidth)
        assert fb.dtype == jnp.int32
        return np.asarray(f)

    def through(m, mode):
        return np.asarray(mapping.lscde_feature_expectation("onehot", feats.fmap, m, demos, gamma, mode)[0])

    np.testing.assert_array_equal(f_of("Proposed"), through(maps.shared, "mean"))
    np.testing.assert_array_equal(f_of("Proposed", "density"), through(maps.shared, "density"))
    np.testing.assert_array_equal(f_of("Proposed", bandwidth="per_dim"), through(maps.per_dim, "mean"))
    np.testing.assert_array_equal(f_of("Proposed (density)"), through(maps.shared, "density"))
    np.testing.assert_array_equal(f_of("Proposed (per-dim)"), through(maps.per_dim, "mean"))
    lin = mapping.linear_feature_expectation("onehot", feats.fmap, maps.linear, demos, gamma)
    np.testing.assert_array_equal(f_of("LinearRegression"), lin)
    np.testing.assert_array_equal(f_of("Optimal"), 1.0)
    np.testing.assert_array_equal(f_of("Random"), 2.0)
    assert not np.array_equal(through(maps.shared, "mean"), through(maps.per_dim, "mean"))
    with pytest.raises(ValueError, match="Proposd"):
        f_of("Proposd")
    with pytest.raises(ValueError, match="lscde.bandwidth"):
        f_of("Proposed", bandwidth="both")


def test_pipeline__estimate_reward_is_reirl_with_grouped_settings():
    F = jax.random.uniform(jax.random.key(0), (40, 5))
    f_hat = F[:3].mean(0)
    hyper, static = reirl.REIRLHyper(jnp.float32(0.05), jnp.float32(1.0)), reirl.REIRLStatic(n_iters=30)
    ours = jax.jit(pipeline.estimate_reward, static_argnames=("static",))(f_hat, F, hyper, static=static)
    api = jaxal.reirl(f_hat, F, config=jaxal.REIRLConfig(epsilon=0.05, step_size=1.0, n_iters=30))
    np.testing.assert_array_equal(ours.theta, api.theta)
    assert hash(static) == hash(reirl.REIRLStatic(n_iters=30))  # a jit static argument


def test_defaults__one_set_shared_by_config_api_and_core():
    assert jaxal.DEFAULT_SIGMA_GRID == config.LSCDEConfig().sigma_grid == defaults.SIGMA_GRID
    assert jaxal.DEFAULT_LAMBDA_GRID == config.LSCDEConfig().lambda_grid == defaults.LAMBDA_GRID
    assert config.LSCDEConfig().per_dim_scale_range == defaults.PER_DIM_SCALE_RANGE
    assert config.METHODS is pipeline.METHODS is defaults.METHODS
    assert config.ExperimentSettings().methods == defaults.DEFAULT_METHODS
    assert config.EXPECTATIONS is mapping.EXPECTATIONS and config.FEATURE_KINDS is features.KINDS
    assert config.LSCDE_SCORES is lscde.SCORES and config.BANDWIDTHS is lscde.BANDWIDTHS


def test_api__types_are_the_core_types():
    assert jaxal.LSCDEMap is mapping.LSCDEMapping and jaxal.LinearMap is mapping.LinearMapping
    assert jaxal.Features is features.Features and jaxal.REIRLResult is reirl.REIRLResult


def test_tabular__goal_masks_allow_everything_without_a_goal():
    next_state, _, _ = mdp.grid_next_state((4, 4))
    m = core_tabular.deterministic(next_state)
    mask, V = tabular.goal_masks(m, jnp.asarray([5, -1], jnp.int32), jnp.float32(0.9), 50)
    assert mask.shape == (2, 16, 9) and bool(jnp.all(mask[1])) and not bool(jnp.all(mask[0]))
    assert float(V[1].max()) == 0.0 and int(jnp.argmax(V[0])) == 5
    # The optimal walk reaches the goal from every start within the grid's diameter.
    traj = core_tabular.start_walks(jax.random.key(0), m, mask[0], 8, 5, uniform=True)
    assert bool(jnp.all(traj[:, -1] == 5))


def test_tabular__implicit_visit_counts_average_like_the_dense_counts():
    traj = jax.random.randint(jax.random.key(0), (7, 6), 0, 10)
    gamma = jnp.float32(0.9)
    dense = core_tabular.visit_features(traj, 10, gamma, None)
    implicit = core_tabular.visit_features(traj, 10, gamma, None, implicit=True)
    assert isinstance(implicit, reirl.VisitCounts) and dense.shape == (7, 10)
    np.testing.assert_allclose(pipeline.mean_features(implicit, 10), dense.mean(0), rtol=1e-6)
    psi = jax.random.uniform(jax.random.key(1), (10, 3))
    np.testing.assert_allclose(core_tabular.visit_features(traj, 10, gamma, psi), dense @ psi, rtol=1e-6)
