"""The public API's coupling of unpaired samples (``jaxal.fit_coupled_mapping``, ``jaxal.apprenticeship(unpaired=)``;
docs/api.md, docs/alignment.md): the engine's stage on the same inputs, the command line's one-line errors before
any work, a linear problem whose correspondence is known, a coupling stopped on its cap flagged and warned of, and
calls without unpaired samples as they were. Small shapes (36 states, 30 unpaired samples), CPU."""

from __future__ import annotations

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxal
from jaxal import config
from jaxal.domains import grid3d2d
from jaxal.engine import repetition
from jaxal.errors import ConfigError
from tests.conftest import tiny_grid_dict

FGW = jaxal.AlignmentConfig(kind="fgw")
# The fit's grids small (compile time); standardised, as x and y have different scales.
LSCDE = jaxal.LSCDEConfig(standardize=True, n_folds=2, sigma_grid=(0.1, 0.3, 1.0, 3.0),
                          lambda_grid=(0.001, 0.01, 0.1, 1.0))
SHIFT = np.array([3.0, -1.0], np.float32)


def _leaves_equal(a, b) -> None:
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb)
    for u, v in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))


@pytest.fixture(scope="module")
def problem():
    """A 6 x 6 grid seen by the expert as its coordinates x and by the learner as y = x / 2 + (3, -1); four states
    are paired, and every state of each space is an unpaired sample, each space shuffled on its own: the true
    partner of expert sample i is known (``truth``)."""
    expert = jaxal.grid_mdp((6, 6))
    xs = np.asarray(expert.state_features, np.float32)
    ys = 0.5 * xs + SHIFT
    learner = jaxal.tabular_mdp(expert.next_state, ys)
    k_pairs, k_x, k_y, k_demos = jax.random.split(jax.random.key(0), 4)
    pairs = np.asarray(jax.random.choice(k_pairs, 36, (4,), replace=False))
    order_x, order_y = np.asarray(jax.random.permutation(k_x, 36)), np.asarray(jax.random.permutation(k_y, 36))
    truth = np.argsort(order_y)[order_x]  # y_u[truth[i]] is the learner state of x_u[i]
    goal = 27
    plan = jaxal.solve(expert, jax.nn.one_hot(goal, 36))
    demos_x = xs[np.asarray(jaxal.sample_trajectories(k_demos, expert, n=6, horizon=12, policy=plan.policy))]
    return dict(xs=xs, ys=ys, learner=learner, x=xs[pairs], y=ys[pairs], x_u=xs[order_x], y_u=ys[order_y],
                truth=truth, goal=goal, demos_x=demos_x, features=jaxal.onehot_features(learner.state_features))


def test_api_alignment__the_coupled_fit_is_the_engine_stage(problem):
    """fit_coupled_mapping with the engine's folds (shuffle_folds=False) is the engine's coupled fit
    (repetition.couple_point, then fit_coupled on its plan) on the same samples, key and settings (the command
    line's sections equal to the API's configs), for all paired samples and for a padded prefix of them
    (sample_weight)."""
    p = problem
    s = config.load(tiny_grid_dict(**{
        "experiment.methods": ["Proposed", "Proposed (OT)"], "domain.n_paired": 4, "alignment.kind": "fgw",
        "lscde.n_kernels": LSCDE.n_kernels, "lscde.standardize": True, "lscde.n_folds": 2,
        "lscde.sigma_grid": list(LSCDE.sigma_grid), "lscde.lambda_grid": list(LSCDE.lambda_grid)}))
    assert s.lscde == LSCDE and s.alignment == FGW
    spec = repetition.repetition_spec(grid3d2d.build(s), s)
    k_centres = jax.random.key(7)
    x, y, x_u, y_u = (jnp.asarray(p[k]) for k in ("x", "y", "x_u", "y_u"))  # the engine holds JAX arrays
    shared = repetition.SharedInputs(x, y, None, k_centres, None, None, None, None, x_u, y_u)
    def engine_stage(dyn, shared, n_c):
        cp = repetition.couple_point(spec, dyn, shared, n_c, 36)
        return repetition.fit_coupled(spec, dyn, shared, n_c, 36, cp.plan), cp

    engine = jax.jit(engine_stage)
    for n_c in (4, 3):
        maps, cp = engine(config.hypers(s), shared, jnp.int32(n_c))
        weight = (np.arange(4) < n_c).astype(np.float32)
        out = jaxal.fit_coupled_mapping(p["x"], p["y"], (p["x_u"], p["y_u"]), key=k_centres, config=s.lscde,
                                        alignment=s.alignment, sample_weight=weight, shuffle_folds=False)
        # Two compiled programs of the same stage agree up to float32 rounding (measured: ~1e-6 relative in the
        # model, ~1e-5 in the cross-validation scores, sums over every pair); what the fit chooses (centres,
        # sigma, lambda) is the same.
        for field in ("kernel_mask", "sigma", "lam"):
            np.testing.assert_array_equal(getattr(out.mapping.model, field), getattr(maps.shared.model, field))
        for u, v in zip(jax.tree.leaves(out.mapping), jax.tree.leaves(maps.shared), strict=True):
            np.testing.assert_allclose(u, v, rtol=1e-4, atol=1e-6)
        assert bool(out.coupling.converged) == bool(cp.converged)
        assert int(out.coupling.n_iters) == int(cp.n_iters) > 0


def _bad_cases(p):
    """(keyword changes of a good fit_coupled_mapping call, the key its ConfigError names)."""
    return [
        ({"alignment": jaxal.AlignmentConfig()}, "alignment.kind"),  # kind none
        ({"unpaired": (np.ones((36, 3), np.float32), p["y_u"])}, "unpaired.x"),
        ({"unpaired": (p["x_u"], p["y_u"][:, :1])}, "unpaired.y"),
        ({"unpaired": (p["x_u"][:3], p["y_u"])}, "unpaired"),  # 3 unpaired expert samples, 4 anchors
        ({"alignment": jaxal.AlignmentConfig(kind="fgw", epsilon=0.0)}, "alignment.epsilon"),
        ({"alignment": jaxal.AlignmentConfig(kind="fgw", epsilon=-0.01)}, "alignment.epsilon"),
        ({"alignment": jaxal.AlignmentConfig(kind="gw", fused_penalty=-1.0)}, "alignment.fused_penalty"),
        ({"alignment": jaxal.AlignmentConfig(kind="fgw", top_k=5), "unpaired": (p["x_u"], p["y_u"][:4])},
         "alignment.top_k"),
        ({"config": jaxal.LSCDEConfig(n_folds=5), "unpaired": (p["x_u"][:4], p["y_u"])}, "lscde.n_folds"),
    ]


def test_api_alignment__bad_input_reads_one_line_naming_its_key_before_any_work(problem):
    p = problem
    good = dict(unpaired=(p["x_u"], p["y_u"]), key=jax.random.key(0), config=LSCDE, alignment=FGW)
    fits, runs = jaxal.fit_coupled_mapping._cache_size(), jaxal.apprenticeship._cache_size()
    for change, key in _bad_cases(p):
        kw = {**good, **change}
        with pytest.raises(ConfigError) as err:
            jaxal.fit_coupled_mapping(p["x"], p["y"], kw.pop("unpaired"), **kw)
        assert err.value.key == key and "\n" not in str(err.value), str(err.value)
        kw = {**good, **change}
        kw.pop("key")
        with pytest.raises(ConfigError) as err:
            jaxal.apprenticeship(jax.random.key(0), (p["x"], p["y"]), p["demos_x"], p["learner"], p["features"],
                                 lscde=kw.pop("config"), **kw)
        assert err.value.key == key and "\n" not in str(err.value), str(err.value)
    # A coupled method without unpaired samples, unpaired samples for the linear map: the argument's ValueError.
    with pytest.raises(ValueError, match=r"^mapping='Proposed \(OT\)'.*unpaired=") as err:
        jaxal.apprenticeship(jax.random.key(0), (p["x"], p["y"]), p["demos_x"], p["learner"], p["features"],
                             mapping="Proposed (OT)", alignment=FGW)
    with pytest.raises(ValueError, match=r"^unpaired: mapping='linear'"):
        jaxal.apprenticeship(jax.random.key(0), (p["x"], p["y"]), p["demos_x"], p["learner"], p["features"],
                             mapping="linear", unpaired=(p["x_u"], p["y_u"]), alignment=FGW)
    with pytest.raises(ValueError, match=r"^unpaired: expected a tuple"):
        jaxal.fit_coupled_mapping(p["x"], p["y"], p["x_u"], key=jax.random.key(0), alignment=FGW)
    # Refused before anything was traced.
    assert jaxal.fit_coupled_mapping._cache_size() == fits and jaxal.apprenticeship._cache_size() == runs


def test_api_alignment__a_known_correspondence_is_recovered_and_improves_the_map(problem):
    """Every unpaired expert sample's row puts its mass on its true partner (the learner's features are an affine
    image of the expert's, so fused GW with anchors has the truth as its optimum), and the coupled fit's
    conditional means are nearer the closed-form map y = x / 2 + (3, -1) than those of the four pairs alone."""
    p = problem
    out = jaxal.fit_coupled_mapping(p["x"], p["y"], (p["x_u"], p["y_u"]), key=jax.random.key(1), config=LSCDE,
                                    alignment=FGW)
    plan = np.asarray(out.coupling.plan)
    assert bool(out.coupling.converged)
    np.testing.assert_array_equal(plan.argmax(axis=1), p["truth"])
    assert np.all(plan[np.arange(36), p["truth"]] > 0.5 * plan.sum(axis=1))  # most of each row's mass
    np.testing.assert_allclose(plan.sum(axis=1), 1.0, rtol=1e-3)  # marginals: one unit per sample
    err = np.abs(np.asarray(out.mapping.conditional_mean(p["xs"])) - p["ys"]).mean()
    alone = jaxal.fit_mapping(p["x"], p["y"], key=jax.random.key(1), config=LSCDE)
    err_alone = np.abs(np.asarray(alone.conditional_mean(p["xs"])) - p["ys"]).mean()
    assert err < err_alone, (err, err_alone)


def test_api_alignment__apprenticeship_maps_through_the_coupled_fit(problem):
    p = problem
    key = jax.random.key(2)
    kw = dict(lscde=LSCDE, reirl=jaxal.REIRLConfig(n_samples=200, n_iters=200), vi=jaxal.VIConfig(n_sweeps=100))
    res = jaxal.apprenticeship(key, (p["x"], p["y"]), p["demos_x"], p["learner"], p["features"],
                               unpaired=(p["x_u"], p["y_u"]), alignment=FGW, **kw)
    # The mapping's key is the first of the two apprenticeship splits its key into (the paired-only path's too).
    fit = jaxal.fit_coupled_mapping(p["x"], p["y"], (p["x_u"], p["y_u"]), key=jax.random.split(key)[0],
                                    config=LSCDE, alignment=FGW)
    _leaves_equal(res.mapping, fit.mapping)
    _leaves_equal(res.coupling, fit.coupling)
    assert bool(res.coupling.converged) and int(res.coupling.n_iters) > 0
    assert int(res.goal) == p["goal"]


def test_api_alignment__a_coupling_stopped_on_its_cap_warns_and_is_flagged(problem):
    p = problem
    capped = dataclasses.replace(FGW, n_iters=1, min_iters=0, tol=1e-12)  # one outer iteration: the cap
    args = (p["x"], p["y"], (p["x_u"], p["y_u"]))
    with pytest.warns(RuntimeWarning, match=r"did not converge.*alignment\.n_iters=1\b"):
        out = jaxal.fit_coupled_mapping(*args, key=jax.random.key(1), config=LSCDE, alignment=capped)
    assert not bool(out.coupling.converged) and int(out.coupling.n_iters) == 1
    # Traced (under the caller's jit or vmap) the flag has no value to warn on: the result holds it.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        shape = jax.eval_shape(lambda k: jaxal.fit_coupled_mapping(*args, key=k, config=LSCDE, alignment=capped),
                               jax.random.key(1))
    assert shape.coupling.converged.shape == () and shape.coupling.converged.dtype == bool


def test_api_alignment__calls_without_unpaired_samples_are_unchanged(problem):
    """No unpaired samples: no coupling in the result, the alignment config is not read, and the result is the
    composition of the paired-only pieces (fit_mapping, eq. 7, reirl, solve) as before."""
    p = problem
    key = jax.random.key(3)
    reirl = jaxal.REIRLConfig(n_samples=200, n_iters=200)
    kw = dict(lscde=LSCDE, reirl=reirl, vi=jaxal.VIConfig(n_sweeps=100))
    res = jaxal.apprenticeship(key, (p["x"], p["y"]), p["demos_x"], p["learner"], p["features"], **kw)
    assert res.coupling is None
    compiled = jaxal.apprenticeship._cache_size()
    _leaves_equal(jaxal.apprenticeship(key, (p["x"], p["y"]), p["demos_x"], p["learner"], p["features"],
                                       alignment=FGW, **kw), res)
    assert jaxal.apprenticeship._cache_size() == compiled  # not read, so not another program
    k_map, k_samples = jax.random.split(key)
    fitted = jaxal.fit_mapping(p["x"], p["y"], key=k_map, config=LSCDE)
    _leaves_equal(res.mapping, fitted)
    f_hat = fitted.feature_expectation(jnp.asarray(p["demos_x"]), p["features"], reirl.gamma)
    np.testing.assert_allclose(res.f_hat, f_hat, rtol=1e-6)
    traj = jaxal.sample_trajectories(k_samples, p["learner"], n=200, horizon=12)
    F = jaxal.trajectory_features(p["learner"], p["features"], traj, reirl.gamma, implicit=True)
    theta = jaxal.reirl(res.f_hat, F, config=reirl).theta
    np.testing.assert_allclose(res.reirl.theta, theta, rtol=1e-5, atol=1e-6)
