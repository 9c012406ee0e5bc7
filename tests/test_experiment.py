"""The batch equals a Python loop over repetitions; traced hyperparameters (config.Hypers) do not retrace."""

from __future__ import annotations

import logging
import threading
import time

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal import config
from jaxal.core import reirl
from jaxal.core.keys import repetition_keys
from jaxal.domains import grid3d2d
from jaxal.engine import batch, chunks, devices
from jaxal.engine.ahead import CompileAhead
from jaxal.engine.repetition import make_repetition
from tests.conftest import assert_same_direction, run_cli, tiny_grid_dict


@pytest.fixture(scope="module")
def tiny():
    s = config.load(tiny_grid_dict(**{"experiment.n_reps": 3}))
    return s, grid3d2d.build(s)


@pytest.fixture(scope="module")
def tiny_result(tiny):
    s, dom = tiny
    return batch.run_batch(dom, s, config.hypers(s))


def _assert_same_repetitions(a: batch.BatchResult, b: batch.BatchResult, reps_a, reps_b) -> None:
    """Every output of repetitions ``reps_a`` of ``a`` is bitwise that of ``reps_b`` of ``b``."""
    assert set(a.metrics) == set(b.metrics) and set(a.fit) == set(b.fit) and set(a.learned) == set(b.learned)
    for group in ("metrics", "learned", "fit"):
        for k, v in getattr(a, group).items():
            # [C, M, n_sweep, R, ...], or [n_sweep, R, ...] for the fit and the chosen models
            lead = 1 if group == "fit" or k.startswith(batch.MODEL_PREFIX) else 3
            idx_a, idx_b = (slice(None),) * lead + (reps_a,), (slice(None),) * lead + (reps_b,)
            np.testing.assert_array_equal(v[idx_a], getattr(b, group)[k][idx_b], err_msg=k)
    np.testing.assert_array_equal(a.theta[:, :, :, reps_a], b.theta[:, :, :, reps_b])


def test_experiment__a_repetition_does_not_depend_on_its_place_in_a_chunk(tiny):
    """One chunk of three copies of the same key: the same outputs, bit for bit, at every position, and those of
    that key in a chunk of other keys (repetitions run one after another, ``experiment.repetitions=loop``). Three,
    because a vectorised reduction over repetitions x conditions x features (3 x 2 x 25 here) rounds the last
    elements in another loop tail when the repetitions are vmapped."""
    s, dom = tiny
    fn = batch.make_batch(dom, s)
    dyn = jax.tree.map(jnp.asarray, config.hypers(s))
    keys = repetition_keys(s.experiment.seed, 3)
    mixed = jax.device_get(fn(dom.params, dyn, keys))
    copies = jax.device_get(fn(dom.params, dyn, keys[np.array([1, 1, 1])]))
    for pos in range(3):
        for got, want in zip(jax.tree.leaves(copies), jax.tree.leaves(mixed), strict=True):
            np.testing.assert_array_equal(np.asarray(got)[pos], np.asarray(want)[1], err_msg=f"position {pos}")


def test_experiment__chunking_and_n_reps_do_not_change_a_repetitions_numbers(tiny, tiny_result, caplog):
    """``experiment.max_batch`` 1, 2 and unset (one chunk of 3), and ``n_reps`` 3 and 5: every output of the
    shared repetitions is bitwise the same (a repetition's outputs are a function of its key and settings). The
    progress log counts the real repetitions of each chunk, not the padded copies."""
    s, dom = tiny
    assert chunks.chunk_size(3) == 3  # tiny_result is one chunk of the 3 keys
    for overrides, reps in (({"experiment.max_batch": 1}, [0, 1, 2]), ({"experiment.max_batch": 2}, [0, 1, 2]),
                            ({"experiment.n_reps": 5}, [0, 1, 2]), ({"experiment.n_reps": 5, "experiment.max_batch": 3},
                                                                   [0, 1, 2])):
        s2 = config.load(tiny_grid_dict(**{"experiment.n_reps": 3, **overrides}))
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="jaxal.progress"):
            other = batch.run_batch(dom, s2, config.hypers(s2))
        _assert_same_repetitions(tiny_result, other, [0, 1, 2], reps)
        if overrides == {"experiment.n_reps": 5, "experiment.max_batch": 3}:  # 3 + (2 and a padded copy)
            lines = [r.getMessage().split(" done")[0] for r in caplog.records if r.name == "jaxal.progress"]
            assert lines == ["repetitions 3/5", "repetitions 5/5"], lines
    # Each repetition is its own: the Random baseline's rewards differ between repetitions.
    rand = s.experiment.methods.index("Random")
    assert not np.allclose(tiny_result.theta[:, rand, :, 0], tiny_result.theta[:, rand, :, 1])


def test_experiment__vmapped_repetitions_give_the_looped_results_by_direction(tiny, tiny_result):
    """``experiment.repetitions=vmap`` runs a chunk's repetitions at once: float32 products over more rows round
    differently and REIRL amplifies one ulp into another iterate, so the two layouts are compared by what is
    defined: the results exactly (losses, terminal states) and the reward's direction to the stopping rule's
    tolerance (``tests.conftest.direction_tolerance``)."""
    s, dom = tiny
    s2 = config.load(tiny_grid_dict(**{"experiment.n_reps": 3, "experiment.repetitions": "vmap"}))
    other = batch.run_batch(dom, s2, config.hypers(s2))
    for name in ("policy_loss_1e-2", "terminal_x", "terminal_y", "constant_reward", "lscde_fallbacks"):
        np.testing.assert_allclose(other.metrics[name], tiny_result.metrics[name], rtol=1e-5, atol=1e-6,
                                   err_msg=name)
    assert_same_direction(other.theta, tiny_result.theta, other.metrics["reirl_iters"],
                          tiny_result.metrics["reirl_iters"], s.reirl.direction_tol, s.reirl.window)
    for k, v in tiny_result.fit.items():
        np.testing.assert_allclose(other.fit[k], v, rtol=1e-5, atol=1e-6, err_msg=k)


def test_experiment__dynamic_change_does_not_retrace(tiny):
    s, dom = tiny
    one = make_repetition(dom, s)
    counted = chex.assert_max_traces(one, n=1)
    fn = jax.jit(counted)
    key = repetition_keys(0, 1)[0]
    dyn = jax.tree.map(jnp.asarray, config.hypers(s))
    jax.block_until_ready(fn(dom.params, dyn, key))
    changed = dyn._replace(
        lscde=dyn.lscde._replace(sigma_grid=dyn.lscde.sigma_grid * 1.5, lambda_grid=dyn.lscde.lambda_grid * 0.5),
        reirl=dyn.reirl._replace(gamma=jnp.asarray(0.9, jnp.float32), epsilon=jnp.asarray(0.1, jnp.float32),
                                 step_size=jnp.asarray(0.5, jnp.float32)),
    )
    jax.block_until_ready(fn(dom.params, changed, key))  # a second trace would raise


def test_experiment__same_seed_same_numbers_and_seeds_differ(tiny, tiny_result):
    s, dom = tiny
    fn = batch.make_batch(dom, s)
    dyn = jax.tree.map(jnp.asarray, config.hypers(s))
    out_a, _, theta_a = fn(dom.params, dyn, repetition_keys(s.experiment.seed, 3))
    out_b, _, theta_b = fn(dom.params, dyn, repetition_keys(s.experiment.seed, 3))
    for name in out_a:
        np.testing.assert_array_equal(np.asarray(out_a[name]), np.asarray(out_b[name]), err_msg=name)
    # The same numbers as the batch run through run_batch (which compiles its own executable).
    np.testing.assert_array_equal(batch.to_layout(np.asarray(theta_a)), tiny_result.theta)
    _, _, theta_c = fn(dom.params, dyn, repetition_keys(s.experiment.seed + 1, 3))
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
    monkeypatch.delenv(devices.CPU_OPT_LEVEL_ENV, raising=False)
    assert devices.compiler_options() == {"xla_backend_optimization_level": 1}
    monkeypatch.setenv(devices.CPU_OPT_LEVEL_ENV, "default")
    assert devices.compiler_options() is None
    monkeypatch.setenv(devices.CPU_OPT_LEVEL_ENV, "3")
    assert devices.compiler_options() == {"xla_backend_optimization_level": 3}
    monkeypatch.setenv(devices.CPU_OPT_LEVEL_ENV, "fast")
    with pytest.raises(config.ConfigError, match="JAXAL_XLA_CPU_OPT_LEVEL='fast': 0, 1, 2, 3 or default"):
        devices.compiler_options()


def test_experiment__optimisation_level_changes_compile_not_results(tiny, monkeypatch):
    """The batch at XLA's default CPU level and at jaxal's level 1: the same numbers (float32 rounding aside)."""
    s, dom = tiny
    out = {}
    for level in ("default", "1"):
        monkeypatch.setenv(devices.CPU_OPT_LEVEL_ENV, level)
        out[level] = batch.run_batch(dom, s, config.hypers(s))
    # Where a rounding difference moves an instance across a stopping threshold, the iterations used and the last
    # residual differ (not the results): those diagnostics are held to what a valid stop is at either level, the
    # residual to the other level's within its tolerance scale.
    # |theta| follows the stopping iteration where the dual is unbounded: theta is compared by its direction.
    stops = {"vi_residual", "vi_sweeps", "reirl_iters", "reirl_stop_reason", "reirl_grad_norm", "reirl_step",
             "reirl_ladder_chunks", "reirl_theta_norm", "reirl_scale_defined"}
    for k, v in out["1"].metrics.items():
        if k not in stops:
            np.testing.assert_allclose(v, out["default"].metrics[k], rtol=1e-4, atol=1e-5, err_msg=k)
    assert_same_direction(out["1"].theta, out["default"].theta, out["1"].metrics["reirl_iters"],
                          out["default"].metrics["reirl_iters"], s.reirl.direction_tol, s.reirl.window)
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
    monkeypatch.setenv(devices.CPU_OPT_LEVEL_ENV, "fast")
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
    real = batch.compile_plan

    def counting(*args):
        compiles.append(threading.current_thread().name)
        return real(*args)

    def build():
        built.append(True)
        return grid3d2d.build(s)

    monkeypatch.setattr(batch, "compile_plan", counting)
    ahead = CompileAhead()
    ahead.start(build, s, config.hypers(s))
    time.sleep(0.3)
    assert built == []  # it waits until the batch running in the foreground has compiled
    ahead.release()
    res = batch.run_batch(dom, s, config.hypers(s), ahead)
    assert built == [True] and compiles == ["jaxal-compile-ahead"]  # the run compiled nothing itself
    assert set(res.metrics) == set(tiny_result.metrics)
    for k, v in tiny_result.metrics.items():
        np.testing.assert_array_equal(res.metrics[k], v, err_msg=k)
    np.testing.assert_array_equal(res.theta, tiny_result.theta)
    ahead.finish()


def test_experiment__a_failed_compile_ahead_leaves_the_compile_to_the_run(tiny, tiny_result, monkeypatch):
    s, dom = tiny
    compiles = []
    real = batch.compile_plan

    def counting(*args):
        compiles.append(threading.current_thread().name)
        return real(*args)

    def broken_build():
        raise RuntimeError("boom")

    monkeypatch.setattr(batch, "compile_plan", counting)
    ahead = CompileAhead()
    ahead.start(broken_build, s, config.hypers(s))
    ahead.release()
    res = batch.run_batch(dom, s, config.hypers(s), ahead)
    assert compiles == [threading.current_thread().name]
    np.testing.assert_array_equal(res.theta, tiny_result.theta)
    # ahead for other settings: not taken by this run
    other = config.load(tiny_grid_dict(**{"experiment.n_reps": 3, "reirl.n_iters": 7}))
    ahead.start(lambda: grid3d2d.build(other), other, config.hypers(other))
    ahead.release()
    batch.run_batch(dom, s, config.hypers(s), ahead)
    assert compiles.count(threading.current_thread().name) == 2
    assert ahead.take(other, config.hypers(other)) is not None  # still there for its own run
    ahead.finish()


def test_experiment__compile_ahead_objects_are_their_owners(tiny):
    """Two owners' compiles do not meet: a run given one object never takes (or waits for) the other's program,
    and a run given none compiles its own."""
    s, dom = tiny
    mine, theirs = CompileAhead(), CompileAhead()
    theirs.start(lambda: grid3d2d.build(s), s, config.hypers(s))
    theirs.release()
    assert mine.take(s, config.hypers(s)) is None
    assert theirs.take(s, config.hypers(s)) is not None
    assert theirs.take(s, config.hypers(s)) is None  # taken once
    theirs.finish()
    mine.finish()
