"""The public Python API (jaxal/api.py) and examples/custom_domain.py, which uses nothing else."""

from __future__ import annotations

import importlib.util
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxal
from jaxal import config
from jaxal.core import lscde, mapping
from jaxal.errors import ConfigError

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _load_example():
    spec = importlib.util.spec_from_file_location("custom_domain", os.path.join(REPO, "examples", "custom_domain.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def example():
    return _load_example()


def test_api__exports_documented_functions():
    for name in jaxal.__all__:
        obj = getattr(jaxal, name)
        if callable(obj) and not name[0].isupper():
            assert obj.__doc__ and "Returns" in obj.__doc__, name


def test_custom_domain__recovers_the_true_goal(example):
    # Three seeds of the rotated-and-scaled learner grid in one vmapped call, small sizes.
    out = example.run(3, seed=1, size=8, goal=(6, 3), n_pairs=40, n_demos=10, horizon=20, n_samples=300,
                      n_iters=200, n_sweeps=200)
    np.testing.assert_array_equal(out["goal"], out["true_goal"])
    np.testing.assert_array_equal(out["reaches_goal"], 1.0)
    assert np.all(out["fallbacks"] == 0)
    assert np.all(out["mean_map_error"] < 0.5 * example.SCALE)  # within half a cell of the goal's features


def test_apprenticeship__linear_mapping_and_no_retrace_on_dynamic_values(example):
    prob = example.make_problem(jax.random.key(3), size=5, goal=(4, 2), n_pairs=20, n_demos=6, horizon=12)
    feats = jaxal.onehot_features(prob.learner.state_features)
    kw = dict(mapping="linear", vi=jaxal.VIConfig(n_sweeps=100))
    before = jaxal.apprenticeship._cache_size()
    res = jaxal.apprenticeship(jax.random.key(0), (prob.x_pairs, prob.y_pairs), prob.demos_x, prob.learner, feats,
                               reirl=jaxal.REIRLConfig(epsilon=0.05, gamma=0.98, n_samples=200, n_iters=100), **kw)
    res2 = jaxal.apprenticeship(jax.random.key(1), (prob.x_pairs, prob.y_pairs), prob.demos_x, prob.learner, feats,
                                reirl=jaxal.REIRLConfig(epsilon=0.1, gamma=0.95, n_samples=200, n_iters=100), **kw)
    # gamma, epsilon and the key are traced: a config's traced fields are array arguments, its static ones
    # (n_samples, n_iters) part of the compiled program.
    assert jaxal.apprenticeship._cache_size() == before + 1
    # The true map is affine, so least squares recovers it and the goal exactly.
    assert int(res.goal) == int(prob.true_goal) == int(res2.goal)
    np.testing.assert_allclose(res.mapping.conditional_mean(prob.x_pairs), prob.y_pairs, atol=1e-4)
    assert res.reward.shape == (25,) and res.policy.shape == (25,) and res.reirl.theta.shape == (25,)


def _pairs(key, n=40):
    kx, ky = jax.random.split(key)
    x = jax.random.uniform(kx, (n, 2), minval=0.0, maxval=5.0)
    y = 0.5 * x[:, ::-1] + 0.05 * jax.random.normal(ky, (n, 2))
    return x, y


def test_fit_mapping__is_the_engine_fit():
    x, y = _pairs(jax.random.key(0))
    key = jax.random.key(5)
    sig, lam = jnp.asarray([0.3, 1.0, 3.0]), jnp.asarray([0.01, 0.1, 1.0])
    m = jaxal.fit_mapping(x, y, key=key, config=jaxal.LSCDEConfig(n_kernels=30, n_folds=4, sigma_grid=sig,
                                                                  lambda_grid=lam), shuffle_folds=False)
    w = jnp.ones(40)
    idx, mask = lscde.choose_centres(key, w, 30)
    data = lscde.LSCDEData(x, y, w, jnp.arange(40) % 4, idx, mask)
    ref = jax.jit(mapping.fit_lscde_mapping, static_argnums=2)(data, lscde.LSCDEHyper(sig, lam), lscde.LSCDEStatic(4))
    np.testing.assert_allclose(m.model.alpha, ref.model.alpha, rtol=1e-5, atol=1e-7)
    assert float(m.sigma) == float(ref.model.sigma) and float(m.lam) == float(ref.model.lam)


@pytest.mark.parametrize("standardize", [False, True])
def test_fit_mapping__density_integrates_to_one_and_mean_follows_the_map(standardize):
    x, y = _pairs(jax.random.key(1))
    m = jaxal.fit_mapping(x, y, key=jax.random.key(2), config=jaxal.LSCDEConfig(standardize=standardize))
    x0 = jnp.asarray([2.0, 3.0])
    step = 0.04
    g = jnp.arange(-1.0, 4.0, step)
    grid = jnp.stack(jnp.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    mass = float(jnp.sum(m.density(x0, grid)) * step**2)  # p(y|x0) over a box holding all its mass
    assert abs(mass - 1.0) < 0.02, mass
    np.testing.assert_allclose(m.conditional_mean(x0), [1.5, 1.0], atol=0.25)
    assert m.conditional_mean(x[None]).shape == (1, 40, 2)  # leading axes broadcast
    assert not bool(jnp.any(m.fallbacks(x)))


def test_feature_expectation__identity_features_are_eq7():
    x, y = _pairs(jax.random.key(4))
    m = jaxal.fit_mapping(x, y, key=jax.random.key(0))
    demos = x[:12].reshape(3, 4, 2)
    gamma = 0.9
    f = m.feature_expectation(demos, jaxal.identity_features(2), gamma)
    manual = jnp.einsum("t,mtd->d", gamma ** jnp.arange(4.0), m.conditional_mean(demos)) / 3
    np.testing.assert_allclose(f, manual, rtol=1e-5)


def test_solve__value_iteration_and_tie_breaking():
    grid = jaxal.grid_mdp((4, 4))
    reward = jax.nn.one_hot(5, 16)
    V, residual = jaxal.value_iteration(grid.next_state, reward, gamma=0.9, n_sweeps=300)
    assert abs(float(V[5]) - 1.0 / (1.0 - 0.9)) < 1e-3 and float(residual) < 1e-5
    sol = jaxal.solve(grid, jnp.zeros(16), gamma=0.9, n_sweeps=10)  # constant reward: stay everywhere
    np.testing.assert_array_equal(sol.policy, int(grid.stay_action))
    nostay = jaxal.tabular_mdp(grid.next_state, grid.state_features)  # stay_action=-1: the lowest index wins
    np.testing.assert_array_equal(jaxal.solve(nostay, jnp.zeros(16), n_sweeps=10).policy, 0)


def test_reirl__visit_counts_equal_dense_features():
    grid = jaxal.grid_mdp((3, 3))
    feats = jaxal.onehot_features(grid.state_features)
    traj = jaxal.sample_trajectories(jax.random.key(0), grid, n=50, horizon=6)
    dense = jaxal.trajectory_features(grid, feats, traj, 0.9)
    implicit = jaxal.trajectory_features(grid, feats, traj, 0.9, implicit=True)
    assert isinstance(implicit, jaxal.VisitCounts) and dense.shape == (50, 9)
    demo = jaxal.trajectory_features(grid, feats, jnp.full((1, 6), 4), 0.9)[0]
    a = jaxal.reirl(demo, dense, config=jaxal.REIRLConfig(n_iters=50))
    b = jaxal.reirl(demo, implicit, config=jaxal.REIRLConfig(n_iters=50))
    # float32, an unbounded dual that FISTA grows to |theta| ~ 800: the two products round apart in proportion
    np.testing.assert_allclose(a.theta, b.theta, rtol=1e-4, atol=1e-6 * float(jnp.abs(a.theta).max()))
    assert int(jnp.argmax(a.theta)) == 4


def test_api__lazy_export_list_matches_the_module():
    import jaxal
    from jaxal import api

    # jaxal/__init__.py lists the API names itself so `import jaxal` does not import JAX; keep them in step.
    assert set(jaxal._API) == set(api.__all__)


def _irrelevant_dim_problem(seed, n=100, side=7, zspan=3.0):
    """Learner (y1, y2) on a 7 x 7 grid; the expert sees (y1, y2, z) with z uniform and irrelevant; demonstrations
    sit at the goal (5, 1) with random z."""
    rng = np.random.default_rng(seed)
    y = rng.integers(0, side, (n, 2)).astype(np.float32)
    x = np.concatenate([y, zspan * rng.integers(0, side, (n, 1))], 1).astype(np.float32)
    goal = np.array([5.0, 1.0], np.float32)
    demos = np.concatenate([np.broadcast_to(goal, (6, 10, 2)), zspan * rng.integers(0, side, (6, 10, 1))], -1)
    return x, y, demos.astype(np.float32), goal


def test_fit_mapping__per_dim_ignores_an_irrelevant_expert_dimension():
    """With an uninformative z, the per-dimension widths down-weight z (relative to its spread, at least five times
    as wide as the informative axes) and the demonstrations' feature expectation puts more of its mass on the goal,
    recovering it more often than eq. 5."""
    mdp = jaxal.grid_mdp((7, 7))
    feats = jaxal.onehot_features(mdp.state_features)
    hits, mass = {"shared": 0, "per_dim": 0}, {"shared": 0.0, "per_dim": 0.0}
    for seed in range(6):
        x, y, demos, goal = _irrelevant_dim_problem(seed)
        gi = int(np.flatnonzero((np.asarray(mdp.state_features) == goal).all(1))[0])
        for bw in ("shared", "per_dim"):
            m = jaxal.fit_mapping(x, y, key=jax.random.key(seed), config=jaxal.LSCDEConfig(bandwidth=bw))
            f = np.asarray(m.feature_expectation(demos, feats, 0.9))
            hits[bw] += int(np.argmax(f) == gi)
            mass[bw] += f[gi] / f.sum() / 6
            if bw == "per_dim":
                assert m.sigma.shape == (5,) and bool(m.per_dim.score <= m.per_dim.shared_score)
                relative = np.asarray(m.sigma[:3]) / x.std(0)
                assert relative[2] >= 5.0 * relative[:2].max(), (seed, relative)
                # off: a width of at least OFF_SPREADS sd of the samples on that dimension (not standardised here)
                spread = np.concatenate([x.std(0), y.std(0)])
                np.testing.assert_array_equal(m.per_dim.off, np.asarray(m.sigma) >= lscde.OFF_SPREADS * spread)
    assert hits["per_dim"] > hits["shared"], hits
    assert mass["per_dim"] > mass["shared"] + 0.2, mass


def _pure_noise_problem(seed, n=100):
    """x = (x1, z): y = sin(2 x1) + noise depends on x1 alone, z is standard normal noise."""
    rng = np.random.default_rng(seed)
    x1, z = rng.uniform(-2.0, 2.0, n), rng.normal(0.0, 1.0, n)
    y = np.sin(2.0 * x1) + 0.1 * rng.normal(size=n)
    return np.stack([x1, z], 1).astype(np.float32), y[:, None].astype(np.float32)


def test_fit_mapping__per_dim_widens_an_axis_of_pure_noise_beyond_the_informative_one():
    """On an expert axis of pure noise the search keeps a width, relative to the axis's spread, at least five times
    the informative axis's, in every draw; its CV score never exceeds the shared optimum's."""
    for seed in range(6):
        x, y = _pure_noise_problem(seed)
        m = jaxal.fit_mapping(x, y, key=jax.random.key(seed), config=jaxal.LSCDEConfig(bandwidth="per_dim"))
        relative = np.asarray(m.sigma[:2]) / x.std(0)
        assert relative[1] >= 5.0 * relative[0], (seed, relative)
        assert bool(m.per_dim.score <= m.per_dim.shared_score)


def test_fit_mapping__bad_bandwidth_settings_read_the_command_lines_error():
    x, y = _pairs(jax.random.key(0))
    for kwargs, name in [({"bandwidth": "perdim"}, "lscde.bandwidth="),
                         ({"bandwidth": "per_dim", "per_dim_scale_range": (1.0,)}, "lscde.per_dim_scale_range="),
                         ({"bandwidth": "per_dim", "per_dim_scale_range": (1.0, 0.0)}, "lscde.per_dim_scale_range="),
                         ({"bandwidth": "per_dim", "per_dim_scale_range": (0.1, 1e7)}, "lscde.per_dim_scale_range="),
                         ({"bandwidth": "per_dim", "per_dim_step": 0.0}, "lscde.per_dim_step="),
                         ({"bandwidth": "per_dim", "per_dim_tol": 1.0}, "lscde.per_dim_tol="),
                         ({"bandwidth": "per_dim", "per_dim_passes": 0}, "lscde.per_dim_passes=")]:
        cfg = jaxal.LSCDEConfig(**kwargs)
        with pytest.raises(ConfigError, match=name) as api_error:
            jaxal.fit_mapping(x, y, key=jax.random.key(1), config=cfg)
        # the same one line as the command line's check of the same section
        with pytest.raises(ConfigError) as cli_error:
            config.validate_sections(config.Settings(domain=None, lscde=cfg))
        assert str(api_error.value) == str(cli_error.value)


def test_apprenticeship__per_dim_bandwidth_reaches_the_fit():
    x, y, demos, goal = _irrelevant_dim_problem(0, n=30)
    mdp = jaxal.grid_mdp((7, 7))
    small = dict(reirl=jaxal.REIRLConfig(n_samples=50, n_iters=20), vi=jaxal.VIConfig(n_sweeps=50))
    res = jaxal.apprenticeship(jax.random.key(0), (x, y), demos, mdp, jaxal.onehot_features(mdp.state_features),
                               lscde=jaxal.LSCDEConfig(bandwidth="per_dim", n_kernels=30), **small)
    assert res.mapping.sigma.shape == (5,) and res.mapping.per_dim is not None
    with pytest.raises(ConfigError, match="lscde.bandwidth="):
        jaxal.apprenticeship(jax.random.key(0), (x, y), demos, mdp, jaxal.onehot_features(mdp.state_features),
                             lscde=jaxal.LSCDEConfig(bandwidth="both", n_kernels=30), **small)
