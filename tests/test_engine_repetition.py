"""The repetition's steps (``jaxal.engine.repetition``), each called alone: composed they give the whole
repetition's outputs, and each does what its line of Algorithm 1 says.

Each step here is compiled on its own, so XLA fuses it differently from the whole repetition's program: float32
outputs agree to rounding (a few ulps, ``_close``), the discrete ones (choices, counts, terminal states, stop
reasons) exactly, and theta by its direction (REIRL's stopping rule, ``tests.conftest.assert_same_direction``).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal import config
from jaxal.core import pipeline
from jaxal.core.keys import repetition_keys, repetition_subkeys
from jaxal.domains import grid3d2d
from jaxal.engine import repetition as R
from tests.conftest import assert_same_direction, tiny_grid_dict


@pytest.fixture(scope="module")
def whole():
    """A tiny grid with a sweep of two points: the spec, its inputs, and the whole repetition's outputs."""
    s = config.load(tiny_grid_dict(**{"experiment.sweep": {"n_paired": [8, 20]}}))
    dom = grid3d2d.build(s)
    spec = R.repetition_spec(dom, s)
    dyn = jax.tree.map(jnp.asarray, config.hypers(s))
    key = repetition_keys(s.experiment.seed, 1)[0]
    out = jax.device_get(jax.jit(R.make_repetition(dom, s))(dom.params, dyn, key))
    shared = jax.jit(functools.partial(R.shared_inputs, spec))(dom.params, dyn, key)
    return spec, dom.params, dyn, key, shared, out


def _close(name, got, want):
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape and got.dtype == want.dtype, name
    if np.issubdtype(want.dtype, np.floating):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6, err_msg=name)
    else:
        np.testing.assert_array_equal(got, want, err_msg=name)


# Diagnostics of where REIRL stopped: a rounding difference may move an instance's stop by an iteration, and with
# it these (test_experiment's optimisation-level test holds them to what a valid stop is).
STOPS = {"reirl_grad_norm", "reirl_theta_norm", "reirl_step", "reirl_ladder_chunks", "reirl_iters",
         "reirl_stop_reason", "vi_residual", "vi_sweeps", "R_hat"}


def test_repetition__the_spec_is_what_the_settings_fix(whole):
    spec, *_ = whole
    assert spec.sweep == (8, 20) and spec.n_max == 20
    assert spec.n_kernels == min(spec.s.lscde.n_kernels, 20)
    assert spec.per_dim  # "Proposed (per-dim)" is among the methods
    assert spec.lscde_static.fold_size == -(-20 // spec.s.lscde.n_folds)
    assert spec.n_conditions == 2 and spec.solvers == ("reirl",)


def test_repetition__shared_inputs_are_drawn_from_the_repetitions_named_keys(whole):
    spec, params, dyn, key, shared, _ = whole
    k = repetition_subkeys(key)
    x, y = spec.domain.paired_samples(params, k.pairs, spec.n_max)
    np.testing.assert_array_equal(shared.x, x)
    np.testing.assert_array_equal(shared.y, y)
    np.testing.assert_array_equal(shared.conditions, np.arange(2))
    # One key for every condition's demonstrations: the start states are paired across goals.
    np.testing.assert_array_equal(shared.x_demos[0, :, 0], shared.x_demos[1, :, 0])
    assert not np.array_equal(shared.x_demos[0], shared.x_demos[1])  # and the goals differ


def test_repetition__a_baseline_is_its_demonstrations_feature_mean_and_none_where_not_run(whole):
    spec, params, dyn, key, shared, _ = whole
    k_opt, k_rand = jax.random.split(repetition_subkeys(key).baselines)
    assert spec.feats.kind == "onehot"  # the grid's psi: a state's indicator
    gamma = float(dyn.reirl.gamma)
    for c in range(2):
        for kind, k, want in (("optimal", k_opt, shared.f_opt), ("random", k_rand, shared.f_rand)):
            f = R.baseline(spec, params, dyn, k, c, kind, 25)
            _close(kind, f, want[c])
            # Eq. 7's empirical mean, computed here: sum_t gamma^t psi(s_t) per demonstration, averaged.
            obs = np.asarray(spec.domain.agent_demos(params, k, c, kind))
            ref = np.zeros(25)
            for row in obs:
                np.add.at(ref, row, gamma ** np.arange(row.size))
            np.testing.assert_allclose(np.asarray(f), ref / obs.shape[0], rtol=1e-5, atol=1e-6, err_msg=kind)
    assert R.baseline(spec._replace(methods=("Proposed",)), params, dyn, k_opt, 0, "optimal", 25) is None


def test_repetition__fit_point_masks_the_samples_beyond_its_sweep_point(whole):
    spec, params, dyn, key, shared, out = whole
    fit = out[1]
    for i, n_c in enumerate(spec.sweep):
        maps, mask = jax.jit(functools.partial(R.fit_point, spec))(dyn, shared.x, shared.y, shared.k_centres, n_c)
        assert float(np.asarray(mask).sum()) == min(spec.n_kernels, n_c)  # centres only among the first n_c
        diag = pipeline.fit_diagnostics(maps, mask)
        assert set(diag) == set(fit)
        for name, value in diag.items():
            _close(name, value, fit[name][i])


def test_repetition__method_features_give_the_baselines_their_own_rows(whole):
    spec, params, dyn, key, shared, _ = whole
    maps, _ = R.fit_point(spec, dyn, shared.x, shared.y, shared.k_centres, spec.n_max)
    f_hat, fallbacks = jax.vmap(functools.partial(R.method_features, spec, dyn, maps))(
        shared.x_demos, shared.f_opt, shared.f_rand)
    m = spec.methods
    assert f_hat.shape == (2, len(m), 25) and fallbacks.shape == (2, len(m))
    np.testing.assert_array_equal(f_hat[:, m.index("Optimal")], shared.f_opt)
    np.testing.assert_array_equal(f_hat[:, m.index("Random")], shared.f_rand)
    assert not np.allclose(f_hat[:, m.index("Proposed")], f_hat[:, m.index("Proposed (density)")], atol=1e-4)


def test_repetition__the_steps_compose_to_the_whole_repetition(whole):
    """sweep_point per sweep point, and inside it reward_stage then evaluate, each compiled alone: the whole
    repetition's metrics, diagnostics and theta."""
    spec, params, dyn, key, shared, (out, fit, theta) = whole
    s = spec.s
    for i, n_c in enumerate(spec.sweep):
        o, f, th = jax.device_get(jax.jit(functools.partial(R.sweep_point, spec))(params, dyn, shared, n_c))
        assert set(o) == set(out) and set(f) == set(fit)
        for name in o:
            if name not in STOPS:
                _close(name, o[name], out[name][i])
        assert_same_direction(th, theta[i], o["reirl_iters"], out["reirl_iters"][i], s.reirl.direction_tol,
                              s.reirl.window)

        # Lines 5 and 6 alone, on the steps before them.
        maps, _ = R.fit_point(spec, dyn, shared.x, shared.y, shared.k_centres, n_c)
        f_hat, _ = jax.vmap(functools.partial(R.method_features, spec, dyn, maps))(
            shared.x_demos, shared.f_opt, shared.f_rand)
        res = jax.jit(functools.partial(R.reward_stage, spec), static_argnums=2)(params, dyn, "reirl", f_hat, shared.F)
        assert_same_direction(np.asarray(res.theta), theta[i], np.asarray(res.n_iters), out["reirl_iters"][i],
                              s.reirl.direction_tol, s.reirl.window)
        # Line 6 on the whole repetition's theta: its greedy policies and what they reach.
        ev = jax.device_get(jax.jit(functools.partial(R.evaluate, spec))(params, dyn, shared.conditions, theta[i],
                                                                          res.theta_half))
        for name in ("terminal_x", "terminal_y", "policy_loss_1e-2", "greedy_policy"):
            _close(name, ev[name], out[name][i])


def test_repetition__one_estimator_stacks_nothing_and_two_stack_along_the_methods():
    a, b = jnp.ones((2, 3, 4)), jnp.zeros((2, 3, 4))
    assert R.stack_rows([a]) is a
    np.testing.assert_array_equal(R.stack_rows([a, b]), np.concatenate([a, b], axis=1))
