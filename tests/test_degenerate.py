"""Degenerate data never gives a NaN or an Inf, and what fell back is counted (docs/reference.md "Degenerate data").

The pipeline cases run the real ``runner.run`` (results.json, tables) on the tiny grid with the paired samples, the
demonstrations or REIRL's samples replaced by degenerate ones. The replacement is switched by flags carried in the
domain's params (traced arrays), so every case shares ONE compiled batch; sigma and lambda are traced values and do
not recompile either. Both the raw arrays of the batch and the written results.json are checked.
"""

from __future__ import annotations

import json
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal import config, runner
from jaxal.core import lscde, mapping, metrics, reirl
from jaxal.domains import grid3d2d
from jaxal.engine import batch as engine_batch
from tests.conftest import tiny_grid_dict

STILL_X = (2.0, 4.0, 5.0)  # the one expert state of the demonstrations that never move (agent projection (2, 4))
SAME_XY = ((2.0, 4.0, 5.0), (2.0, 4.0))  # the one paired sample repeated n_c times
FLAGS = ("dup", "same", "still", "equal")


def _flags(**on) -> dict:
    return {k: jnp.asarray(bool(on.get(k, False))) for k in FLAGS}


def _degenerate_domain(base):
    """The tiny grid with degenerate data switched on by flags in ``params = (grid params, flags)``."""

    def paired(p, key, n):
        x, y = base.paired_samples(p[0], key, n)
        f = p[1]
        twice = jnp.arange(n) % (n // 2)  # every sample appears twice
        x, y = jnp.where(f["dup"], x[twice], x), jnp.where(f["dup"], y[twice], y)
        x = jnp.where(f["same"], jnp.broadcast_to(jnp.asarray(SAME_XY[0], x.dtype), x.shape), x)
        y = jnp.where(f["same"], jnp.broadcast_to(jnp.asarray(SAME_XY[1], y.dtype), y.shape), y)
        return x, y

    def demos(p, key, c):
        x = base.expert_demos(p[0], key, c)
        return jnp.where(p[1]["still"], jnp.broadcast_to(jnp.asarray(STILL_X, x.dtype), x.shape), x)

    def samples(p, key):
        obs = base.reirl_samples(p[0], key)
        return jnp.where(p[1]["equal"], jnp.zeros_like(obs), obs)  # every trajectory stays in state 0

    return base._replace(
        params=(base.params, _flags()),
        paired_samples=paired,
        expert_demos=demos,
        agent_demos=lambda p, k, c, kind: base.agent_demos(p[0], k, c, kind),
        reirl_samples=samples,
        trajectory_features=lambda p, obs, gamma: base.trajectory_features(p[0], obs, gamma),
        evaluate=lambda p, *args: base.evaluate(p[0], *args),
    )


@pytest.fixture(scope="module")
def degenerate():
    s = config.load(tiny_grid_dict())
    dom = _degenerate_domain(grid3d2d.build(s))
    return s, dom, engine_batch.make_batch(dom, s)  # compiled once, on the first case


def _strict_json(path) -> dict:
    def refuse(name):
        raise AssertionError(f"{name} in {path}")

    with open(path) as fh:
        return json.load(fh, parse_constant=refuse)


def _nulls(obj, where=""):
    if obj is None:
        return [where]
    if isinstance(obj, dict):
        return [n for k, v in obj.items() for n in _nulls(v, f"{where}.{k}")]
    if isinstance(obj, list):
        return [n for i, v in enumerate(obj) for n in _nulls(v, f"{where}[{i}]")]
    if isinstance(obj, float):
        assert math.isfinite(obj), where
    return []


def _run(degenerate, monkeypatch, tmp_path, flags=None, **dynamic):
    """runner.run on the degenerate domain: (results.json as a dict, the raw BatchResult)."""
    s0, dom, fn = degenerate
    s = config.load(tiny_grid_dict(**dynamic))
    # Only traced values (config.Hypers) may differ from the compiled batch's settings.
    assert config.hypers(s).lscde.sigma_grid.shape == config.hypers(s0).lscde.sigma_grid.shape
    assert s.domain == s0.domain and s.reirl == s0.reirl and s.experiment == s0.experiment
    seen = {}
    run_batch = engine_batch.run_batch

    def recording(domain, settings, dyn, ahead=None):
        seen["res"] = run_batch(domain, settings, dyn, ahead)
        return seen["res"]

    # The runner builds through the registered spec, so the degenerate build replaces the spec's.
    spec = grid3d2d.SPEC._replace(build=lambda settings: dom._replace(params=(dom.params[0], flags or _flags())))
    monkeypatch.setattr(config, "domain_module", lambda name: spec)
    monkeypatch.setattr(engine_batch, "make_batch", lambda domain, settings, *mesh: fn)
    monkeypatch.setattr(engine_batch, "run_batch", recording)
    runner.run(s, {"case": str(tmp_path)}, str(tmp_path), time.perf_counter())
    res = seen["res"]
    for name, value in {**res.metrics, **res.fit, "theta": res.theta}.items():
        value = np.asarray(value)
        if np.issubdtype(value.dtype, np.floating):
            assert np.all(np.isfinite(value)), f"non-finite {name}"
    out = _strict_json(tmp_path / "results.json")
    for part in ("per_repetition", "lscde", "summary", "timing"):
        assert not _nulls(out[part], part), _nulls(out[part], part)
    for table in ("table1.csv", "table2.csv"):
        text = (tmp_path / table).read_text()
        assert "nan" not in text.lower() and "inf" not in text.lower(), text
    return out, res


def _metric(out, method, name, condition=None):
    conds = [condition] if condition else list(out["per_repetition"])
    return np.asarray([out["per_repetition"][c][method][name] for c in conds], float)


N_REPS, N_CONDITIONS, N_STEPS = 2, 2, 5 * 10  # tiny grid: 2 repetitions, 2 goals, 5 demos x 10 steps


def test_degenerate__reference_case_has_no_fallback(degenerate, monkeypatch, tmp_path):
    out, _ = _run(degenerate, monkeypatch, tmp_path)
    assert out["summary"]["lscde_fallbacks"] == 0 and out["summary"]["lscde_all_alpha_zero"] == 0


def test_degenerate__duplicated_paired_samples(degenerate, monkeypatch, tmp_path):
    out, _ = _run(degenerate, monkeypatch, tmp_path, _flags(dup=True))
    assert out["summary"]["reirl_nonfinite_steps"] == 0


def test_degenerate__all_paired_samples_identical(degenerate, monkeypatch, tmp_path):
    """One pair repeated: every centre is the same point, LSCDE maps everything to y = (2, 4)."""
    out, _ = _run(degenerate, monkeypatch, tmp_path, _flags(same=True))
    for method in ("Proposed", "Proposed (density)"):
        np.testing.assert_array_equal(_metric(out, method, "terminal_x"), 2.0)
        np.testing.assert_array_equal(_metric(out, method, "terminal_y"), 4.0)
    assert np.all(np.isfinite(_metric(out, "LinearRegression", "policy_loss_1e-2")))  # minimum-norm lstsq


def test_degenerate__demonstrations_that_never_leave_one_state(degenerate, monkeypatch, tmp_path):
    """f_hat sits on one state, outside the hull of the samples: the dual is unbounded, theta grows, and the reward
    peaks where the expert stays (the agent projection (2, 4) under the exact linear map)."""
    out, _ = _run(degenerate, monkeypatch, tmp_path, _flags(still=True))
    np.testing.assert_array_equal(_metric(out, "LinearRegression", "terminal_x"), 2.0)
    np.testing.assert_array_equal(_metric(out, "LinearRegression", "terminal_y"), 4.0)
    assert np.all(_metric(out, "LinearRegression", "reirl_theta_norm") > 1.0)


def test_degenerate__reirl_sampled_features_all_equal(degenerate, monkeypatch, tmp_path):
    """Every sampled trajectory stays in state 0: F has N equal rows, softmax(F theta) is uniform."""
    out, res = _run(degenerate, monkeypatch, tmp_path, _flags(equal=True))
    assert out["summary"]["reirl_nonfinite_steps"] == 0
    assert np.all(np.isfinite(res.metrics["reirl_grad_norm"]))


def test_degenerate__everything_at_once(degenerate, monkeypatch, tmp_path):
    out, _ = _run(degenerate, monkeypatch, tmp_path, _flags(same=True, still=True, equal=True))
    assert out["summary"]["reirl_nonfinite_steps"] == 0


def test_degenerate__sigma_far_too_small(degenerate, monkeypatch, tmp_path):
    """sigma = 1e-6..1e-4 on a unit lattice: every kernel between distinct points underflows, but eq. 7 and the CV
    score are computed in log space, so no model is empty and nothing falls back."""
    out, _ = _run(degenerate, monkeypatch, tmp_path, _flags(dup=True), **{"lscde.sigma_grid": [1e-6, 1e-5, 1e-4]})
    assert out["summary"]["lscde_all_alpha_zero"] == 0 and out["summary"]["lscde_fallbacks"] == 0
    assert np.all(np.asarray(out["lscde"]["sigma"]) <= 1e-4)


def test_degenerate__sigma_far_too_large(degenerate, monkeypatch, tmp_path):
    """sigma = 1e4..1e6: every kernel is 1, H is rank one, every Cholesky factorisation fails in float32: alpha = 0
    in every fit, and every demonstration sample of the three LSCDE methods falls back to its nearest centre."""
    out, _ = _run(degenerate, monkeypatch, tmp_path, **{"lscde.sigma_grid": [1e4, 1e5, 1e6]})
    assert out["summary"]["lscde_all_alpha_zero"] == N_REPS
    assert out["summary"]["lscde_fallbacks"] == N_REPS * N_CONDITIONS * 3 * N_STEPS
    assert np.all(_metric(out, "LinearRegression", "lscde_fallbacks") == 0)


@pytest.mark.parametrize("grid", [[1e-12, 1e-11, 1e-10], [1e10, 1e11, 1e12]], ids=["bottom", "top"])
def test_degenerate__lambda_at_the_edges_of_its_range(degenerate, monkeypatch, tmp_path, grid):
    out, _ = _run(degenerate, monkeypatch, tmp_path, **{"lscde.lambda_grid": grid})
    summary = out["summary"]
    # The count is the number of repetitions whose fit came out empty, per repetition in results.json.
    empty = np.asarray(out["lscde"]["all_alpha_zero"], bool).ravel()
    assert empty.size == N_REPS and summary["lscde_all_alpha_zero"] == int(empty.sum())
    if empty.any():  # a failed factorisation is an empty model: every demonstration step of both modes falls back
        assert summary["lscde_fallbacks"] >= int(empty.sum()) * N_CONDITIONS * 2 * N_STEPS
    if grid[0] >= 1e10:  # a huge ridge shrinks alpha but leaves it positive: no fallback
        assert summary["lscde_all_alpha_zero"] == 0 and summary["lscde_fallbacks"] == 0


# ---------------------------------------------------------------------------------------------------------
# The same cases on the kernels directly (float32, no pipeline)


def _cv(x, y, sigma_grid, lambda_grid, n_folds=4):
    n = x.shape[0]
    centre_idx, mask = lscde.choose_centres(jax.random.key(0), jnp.ones(n), n)
    hyper = lscde.LSCDEHyper(jnp.asarray(sigma_grid, jnp.float32), jnp.asarray(lambda_grid, jnp.float32))
    data = lscde.LSCDEData(jnp.asarray(x), jnp.asarray(y), jnp.ones(n), jnp.arange(n) % n_folds, centre_idx, mask)
    return mapping.fit_lscde_mapping(data, hyper, lscde.LSCDEStatic(n_folds))


@jax.jit
def _identical_samples_case(sigma, lam):
    x = jnp.full((12, 3), 2.0, jnp.float32)
    y = jnp.full((12, 2), 4.0, jnp.float32)
    fit = _cv(x, y, sigma[None], lam[None])
    xq = jnp.asarray([[2.0, 4.0, 5.0], [2.0, 2.0, 2.0], [100.0, -50.0, 3.0]], jnp.float32)
    m, fb = jax.vmap(lambda q: mapping.lscde_conditional_mean(fit, q))(xq)
    logp = jax.vmap(lambda q: lscde.log_density(fit.model, q, jnp.asarray([4.0, 4.0])))(xq)
    return fit, m, fb, logp


@pytest.mark.parametrize("sigma", [1e-6, 1.0, 1e6])
@pytest.mark.parametrize("lam", [1e-12, 1e12])
def test_degenerate__lscde_kernels_on_identical_samples(sigma, lam):
    fit, m, fb, logp = _identical_samples_case(jnp.float32(sigma), jnp.float32(lam))
    assert np.all(np.isfinite(np.asarray(fit.cv.scores))) and np.all(np.isfinite(np.asarray(fit.model.alpha)))
    np.testing.assert_allclose(np.asarray(m), 4.0, rtol=1e-6)  # every centre is y = (4, 4): fallback or not
    assert not np.any(np.isnan(np.asarray(logp)))
    assert bool(jnp.all(fb)) == (not bool(jnp.any(fit.model.alpha > 0)))


_reirl = jax.jit(reirl.reirl, static_argnames=("static",))


def test_degenerate__reirl_with_equal_rows_and_one_state_demonstrations():
    K, N = 6, 50
    F = np.zeros((N, K), np.float32)
    F[:, 0] = 10.0  # every sample stays in state 0
    f_far = np.zeros(K, np.float32)
    f_far[3] = 10.0  # demonstrations that stay in state 3: unbounded dual
    res = _reirl(jnp.asarray(f_far), jnp.asarray(F), reirl.REIRLHyper(0.05, 1.0), reirl.REIRLStatic(200, 12))
    assert np.all(np.isfinite(np.asarray(res.theta))) and int(res.nonfinite_steps) == 0
    assert int(np.argmax(res.theta)) == 3 and float(jnp.linalg.norm(res.theta)) > 100.0
    same = _reirl(jnp.asarray(F[0]), jnp.asarray(F), reirl.REIRLHyper(0.05, 1.0),
                  reirl.REIRLStatic(200, 12))  # f_hat equal to every sample
    np.testing.assert_array_equal(np.asarray(same.theta), 0.0)
    ties = metrics.argmax_ties(jnp.asarray(same.theta))
    assert bool(jnp.all(ties))  # a constant reward: every state ties, counted as constant_reward
    loss = metrics.policy_loss(jnp.linspace(0.0, 1.0, K), jnp.asarray(same.theta))
    assert float(loss) == pytest.approx(0.5)
