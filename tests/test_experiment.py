"""The batch equals a Python loop over repetitions; Dynamic hyperparameters do not retrace."""

from __future__ import annotations

import threading
import time

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal import config, experiment, progress
from jaxal.core import reirl
from jaxal.domains import grid3d2d
from tests.conftest import run_cli, tiny_grid_dict


@pytest.fixture(scope="module")
def tiny():
    s = config.load(tiny_grid_dict(**{"experiment.n_reps": 3}))
    return s, grid3d2d.build(s)


@pytest.fixture(scope="module")
def tiny_result(tiny):
    s, dom = tiny
    return experiment.run_batch(dom, s, config.dynamic(s))


def test_experiment__batch_equals_loop_over_repetitions(tiny, tiny_result):
    s, dom = tiny
    res = tiny_result
    assert res.batch_shape == (2, len(config.METHODS), 1, 3)
    one = jax.jit(experiment.make_repetition(dom, s))
    dyn = jax.tree.map(jnp.asarray, config.dynamic(s))
    keys = experiment.repetition_keys(s.experiment.seed, s.experiment.n_reps)
    for r in range(3):
        out, fit, theta = one(dom.params, dyn, keys[r])
        looped_theta = np.moveaxis(np.asarray(theta), 0, 2)
        # float32 products batched differently round differently; compare relative to the scale of theta.
        scale = np.max(np.abs(looped_theta), axis=-1, keepdims=True) + 1e-12
        np.testing.assert_allclose(res.theta[:, :, :, r] / scale, looped_theta / scale, atol=1e-3)
        for name, value in out.items():
            looped = np.moveaxis(np.asarray(value), 0, 2)
            if name == "vi_residual":  # the rounding floor of |V| ~ |R| / (1 - gamma), not a result
                continue
            # Continuous REIRL diagnostics follow float32 reassociation along the iterations; the results
            # (losses, terminal states, shares, flags) must agree to float precision.
            rtol = 1e-2 if name.startswith("reirl_") else 1e-5
            batched = res.metrics if name in res.metrics else res.learned  # R_hat, greedy_policy: learned arrays
            np.testing.assert_allclose(batched[name][:, :, :, r], looped, rtol=rtol, atol=1e-5, err_msg=name)
        np.testing.assert_allclose(res.fit["sigma"][:, r], np.asarray(fit["sigma"]))


def test_experiment__dynamic_change_does_not_retrace(tiny):
    s, dom = tiny
    one = experiment.make_repetition(dom, s)
    counted = chex.assert_max_traces(one, n=1)
    fn = jax.jit(counted)
    key = experiment.repetition_keys(0, 1)[0]
    dyn = jax.tree.map(jnp.asarray, config.dynamic(s))
    jax.block_until_ready(fn(dom.params, dyn, key))
    changed = dyn._replace(
        sigma_grid=dyn.sigma_grid * 1.5, lambda_grid=dyn.lambda_grid * 0.5, gamma=jnp.asarray(0.9, jnp.float32),
        epsilon=jnp.asarray(0.1, jnp.float32), step_size=jnp.asarray(0.5, jnp.float32),
    )
    jax.block_until_ready(fn(dom.params, changed, key))  # a second trace would raise


def test_experiment__same_seed_same_numbers_and_seeds_differ(tiny, tiny_result):
    s, dom = tiny
    fn = experiment.make_batch(dom, s)
    dyn = jax.tree.map(jnp.asarray, config.dynamic(s))
    out_a, _, theta_a = fn(dom.params, dyn, experiment.repetition_keys(s.experiment.seed, 3))
    out_b, _, theta_b = fn(dom.params, dyn, experiment.repetition_keys(s.experiment.seed, 3))
    for name in out_a:
        np.testing.assert_array_equal(np.asarray(out_a[name]), np.asarray(out_b[name]), err_msg=name)
    # The same numbers as the batch run through run_batch (which compiles its own executable).
    np.testing.assert_array_equal(experiment._to_layout(np.asarray(theta_a)), tiny_result.theta)
    _, _, theta_c = fn(dom.params, dyn, experiment.repetition_keys(s.experiment.seed + 1, 3))
    assert not np.array_equal(np.asarray(theta_a), np.asarray(theta_c))


def test_experiment__optimal_baseline_is_exact(tiny, tiny_result):
    s, dom = tiny
    res = tiny_result
    opt = s.experiment.methods.index("Optimal")
    np.testing.assert_array_equal(res.metrics["policy_loss_1e-2"][:, opt], 0.0)
    goals = np.asarray(s.domain.goals)[:, :2]
    for c in range(2):
        np.testing.assert_array_equal(res.metrics["terminal_x"][c, opt], goals[c, 0])
        np.testing.assert_array_equal(res.metrics["terminal_y"][c, opt], goals[c, 1])


def test_experiment__cpu_compiler_options_follow_the_environment(monkeypatch):
    monkeypatch.delenv(experiment.CPU_OPT_LEVEL_ENV, raising=False)
    assert experiment.compiler_options() == {"xla_backend_optimization_level": 1}
    monkeypatch.setenv(experiment.CPU_OPT_LEVEL_ENV, "default")
    assert experiment.compiler_options() is None
    monkeypatch.setenv(experiment.CPU_OPT_LEVEL_ENV, "3")
    assert experiment.compiler_options() == {"xla_backend_optimization_level": 3}
    monkeypatch.setenv(experiment.CPU_OPT_LEVEL_ENV, "fast")
    with pytest.raises(config.ConfigError, match="JAXAL_XLA_CPU_OPT_LEVEL='fast': 0, 1, 2, 3 or default"):
        experiment.compiler_options()


def test_experiment__optimisation_level_changes_compile_not_results(tiny, monkeypatch):
    """The batch at XLA's default CPU level and at jaxal's level 1: the same numbers (float32 rounding aside)."""
    s, dom = tiny
    out = {}
    for level in ("default", "1"):
        monkeypatch.setenv(experiment.CPU_OPT_LEVEL_ENV, level)
        out[level] = experiment.run_batch(dom, s, config.dynamic(s))
    # Where a rounding difference moves an instance across a stopping threshold, the iterations used and the last
    # residual differ (not the results): those diagnostics are held to what a valid stop is at either level, the
    # residual to the other level's within its tolerance scale.
    stops = {"vi_residual", "vi_sweeps", "reirl_iters", "reirl_stop_reason", "reirl_grad_norm", "reirl_step",
             "reirl_ladder_chunks"}
    for k, v in out["1"].metrics.items():
        if k not in stops:
            np.testing.assert_allclose(v, out["default"].metrics[k], rtol=1e-4, atol=1e-5, err_msg=k)
    for m in out.values():
        iters, reason = np.asarray(m.metrics["reirl_iters"]), np.asarray(m.metrics["reirl_stop_reason"])
        assert np.all((iters >= 1) & (iters <= s.reirl.n_iters)), iters
        assert np.all(iters[reason == reirl.STOP_CAP] == s.reirl.n_iters), (reason, iters)
        assert set(np.unique(reason)) <= {reirl.STOP_CAP, reirl.STOP_GRADIENT, reirl.STOP_DIRECTION}
        assert np.all(np.asarray(m.metrics["vi_sweeps"]) <= s.vi.n_sweeps)
    scale = 1e-5 * np.abs(out["default"].metrics["vi_residual"]).max()
    np.testing.assert_allclose(out["1"].metrics["vi_residual"], out["default"].metrics["vi_residual"], rtol=0.1,
                               atol=scale)


def test_experiment__cli_rejects_a_bad_opt_level_before_building(tmp_path, tiny_grid, monkeypatch):
    monkeypatch.setenv(experiment.CPU_OPT_LEVEL_ENV, "fast")
    proc = run_cli(tiny_grid, tmp_path / "run", timeout=120)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert lines == ["jaxal: error: invalid config: JAXAL_XLA_CPU_OPT_LEVEL='fast': 0, 1, 2, 3 or default"], lines
    assert "domain grid3d2d: building" not in proc.stdout  # refused before the domain is built


# --- every method and condition is what its name says -------------------------------------------------------


def test_experiment__methods_are_what_their_names_say(tiny, tiny_result):
    """Density is not mean; LinearRegression is neither LSCDE mode; Random is not Optimal (per repetition)."""
    s, _ = tiny
    theta, methods = tiny_result.theta, s.experiment.methods
    P, D, L, O, R = (methods.index(m) for m in ("Proposed", "Proposed (density)", "LinearRegression", "Optimal",
                                                 "Random"))
    for c in range(theta.shape[0]):
        for r in range(theta.shape[3]):
            for a, b in ((P, D), (P, L), (D, L), (O, R)):
                assert not np.allclose(theta[c, a, 0, r], theta[c, b, 0, r], rtol=1e-3, atol=1e-3), (c, r, a, b)


def test_experiment__linear_regression_reaches_each_conditions_goal(tiny, tiny_result):
    """On the grid the agent's features are the first two expert coordinates, an exactly linear map: the
    LinearRegression demonstrations are the expert's own, projected, so argmax R_hat is each condition's goal
    (and the policy loss 0). A condition fed another condition's demonstrations lands on that one's goal."""
    s, _ = tiny
    m = s.experiment.methods.index("LinearRegression")
    for c, goal in enumerate(s.domain.goals):
        np.testing.assert_array_equal(tiny_result.metrics["terminal_x"][c, m], goal[0])
        np.testing.assert_array_equal(tiny_result.metrics["terminal_y"][c, m], goal[1])
        np.testing.assert_array_equal(tiny_result.metrics["policy_loss_1e-2"][c, m], 0.0)


def test_experiment__random_baseline_does_not_find_the_goal(tiny, tiny_result):
    """Random demonstrations (5 uniform walks of 10 steps) leave no mark at the goal: its loss is positive where
    Optimal's is 0, in every condition."""
    s, _ = tiny
    loss = tiny_result.metrics["policy_loss_1e-2"]
    rand, opt = s.experiment.methods.index("Random"), s.experiment.methods.index("Optimal")
    for c in range(loss.shape[0]):
        assert np.mean(loss[c, rand]) > 1.0 and np.all(loss[c, opt] == 0.0), loss[c, rand]


def test_experiment__max_batch_gives_the_numbers_of_the_plain_batch(tiny, tiny_result):
    """``experiment.max_batch=2`` (a scan over chunks of 2 keys, the last padded with a copy of the last key) gives
    the plain batch's numbers: REIRL runs every instance in its own loop and no stage mixes repetitions. Bit for
    bit, except Proposed (density), whose eq. 7 product over the [b, S] kernel table is a batched matrix product
    that XLA rounds differently for another batch size (float32 rounding, ~1e-7 relative)."""
    s, dom = tiny
    assert progress.chunk_size(3) == 3  # tiny_result is one vmap over the 3 keys
    s2 = config.load(tiny_grid_dict(**{"experiment.n_reps": 3, "experiment.max_batch": 2}))
    chunked = experiment.run_batch(dom, s2, config.dynamic(s2))
    exact = [i for i, m in enumerate(s.experiment.methods) if m != "Proposed (density)"]
    density = s.experiment.methods.index("Proposed (density)")
    assert set(chunked.metrics) == set(tiny_result.metrics)
    for name, value in tiny_result.metrics.items():
        np.testing.assert_array_equal(chunked.metrics[name][:, exact], value[:, exact], err_msg=name)
        if name == "vi_residual" or name.startswith("reirl_"):  # rounding floors and float32 diagnostics
            continue
        np.testing.assert_allclose(chunked.metrics[name][:, density], value[:, density], rtol=1e-5, atol=1e-5,
                                   err_msg=name)
    np.testing.assert_array_equal(chunked.theta[:, exact], tiny_result.theta[:, exact])
    scale = np.max(np.abs(tiny_result.theta[:, density]), axis=-1, keepdims=True) + 1e-12
    np.testing.assert_allclose(chunked.theta[:, density] / scale, tiny_result.theta[:, density] / scale, atol=1e-5)
    for name, value in tiny_result.fit.items():
        np.testing.assert_array_equal(chunked.fit[name], value, err_msg=name)
    # Each repetition is its own: the Random baseline's rewards differ between repetitions.
    rand = s.experiment.methods.index("Random")
    assert not np.allclose(chunked.theta[:, rand, :, 0], chunked.theta[:, rand, :, 1])


def test_experiment__proposed_loses_less_than_random(tiny, tiny_result):
    """The paper's outcome (Table I) at this size: Proposed's policy loss is below the Random baseline's, on
    average over the repetitions, in every condition."""
    s, _ = tiny
    loss = tiny_result.metrics["policy_loss_1e-2"][:, :, 0]
    P, R = s.experiment.methods.index("Proposed"), s.experiment.methods.index("Random")
    assert np.all(loss[:, P].mean(axis=-1) < loss[:, R].mean(axis=-1)), loss[:, [P, R]]


def test_experiment__a_batch_compiled_ahead_is_the_one_run(tiny, tiny_result, monkeypatch):
    s, dom = tiny
    compiles, built = [], []
    real = experiment._compile

    def counting(*args):
        compiles.append(threading.current_thread().name)
        return real(*args)

    def build():
        built.append(True)
        return grid3d2d.build(s)

    monkeypatch.setattr(experiment, "_compile", counting)
    experiment.compile_ahead(build, s, config.dynamic(s))
    time.sleep(0.3)
    assert built == []  # it waits until the batch running in the foreground has compiled
    experiment.release_ahead()
    res = experiment.run_batch(dom, s, config.dynamic(s))
    assert built == [True] and compiles == ["jaxal-compile-ahead"]  # the run compiled nothing itself
    assert set(res.metrics) == set(tiny_result.metrics)
    for k, v in tiny_result.metrics.items():
        np.testing.assert_array_equal(res.metrics[k], v, err_msg=k)
    np.testing.assert_array_equal(res.theta, tiny_result.theta)


def test_experiment__a_failed_compile_ahead_leaves_the_compile_to_the_run(tiny, tiny_result, monkeypatch):
    s, dom = tiny
    compiles = []
    real = experiment._compile

    def counting(*args):
        compiles.append(threading.current_thread().name)
        return real(*args)

    def broken_build():
        raise RuntimeError("boom")

    monkeypatch.setattr(experiment, "_compile", counting)
    experiment.compile_ahead(broken_build, s, config.dynamic(s))
    experiment.release_ahead()
    res = experiment.run_batch(dom, s, config.dynamic(s))
    assert compiles == [threading.current_thread().name]
    np.testing.assert_array_equal(res.theta, tiny_result.theta)
    # ahead for other settings: not taken by this run
    other = config.load(tiny_grid_dict(**{"experiment.n_reps": 3, "reirl.n_iters": 7}))
    experiment.compile_ahead(lambda: grid3d2d.build(other), other, config.dynamic(other))
    experiment.release_ahead()
    experiment.run_batch(dom, s, config.dynamic(s))
    assert compiles.count(threading.current_thread().name) == 2
    assert experiment._take_ahead(other, config.dynamic(other)) is not None  # still there for its own run
    experiment.finish_ahead()
