"""REIRL (jaxal/core/reirl.py; docs/design.md 3.3) against the float64 NumPy oracle reference/reirl_ref.py,
autodiff, and the implicit one-hot feature matrix (VisitCounts) against the dense one."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal.core import mdp, reirl
from reference import reirl_ref

N, K = 60, 6
_reirl = jax.jit(reirl.reirl, static_argnames=("static",))
# The stopping rules switched off: exactly n_iters iterations (the fixed-count algorithm).
OFF = dict(until_converged=False)
PROBLEMS = [(1.0, True, 0.05), (1.0, False, 0.05), (10.0, True, 0.05), (10.0, False, 0.5), (1.0, True, 0.0)]


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


def _problem(seed=0, scale=1.0, bounded=True):
    """F [N, K] of sampled counts and f_hat inside (bounded dual) or outside (unbounded) their hull."""
    rng = np.random.default_rng(seed)
    F = scale * rng.uniform(0, 3, (N, K))
    f_hat = F[: N // 4].mean(0) if bounded else F.max(0) + 0.5 * scale
    return f_hat, F


def _visits(seed=0, n=N, horizon=12, n_states=9, gamma=0.9):
    rng = np.random.default_rng(seed)
    states = rng.integers(0, n_states, (n, horizon)).astype(np.int32)
    states[:, 0] = rng.integers(0, 3, n)  # leave some states unvisited at t = 0 only, others never
    states[states == n_states - 1] = 0  # the last state is never visited: a zero column of F
    discount = gamma ** np.arange(horizon)
    return reirl.VisitCounts(jnp.asarray(states), jnp.asarray(discount)), states, discount


# ---------------------------------------------------------------- against the float64 oracle


@pytest.mark.parametrize("accelerate", [False, True])
@pytest.mark.parametrize("scale,bounded,eps", PROBLEMS)
def test_reirl__matches_reference(x64, scale, bounded, eps, accelerate):
    """Same f_hat and F, float64, 300 iterations (stopping rules off), plain and accelerated: the same iterates.
    scale 10 makes the curvature ~100, so every iteration backtracks from t0 = 1; unbounded duals grow and still
    agree."""
    f_hat, F = _problem(scale=scale, bounded=bounded)
    res = _reirl(f_hat, F, reirl.REIRLHyper(eps, 1.0),
                 reirl.REIRLStatic(n_iters=300, max_backtracks=12, accelerate=accelerate, **OFF))
    theta_ref, info = reirl_ref.reirl(f_hat, F, eps, 1.0, 300, 12, return_info=True, accelerate=accelerate)
    assert res.theta.dtype == jnp.float64
    assert int(res.n_iters) == 300 and int(res.stop_reason) == reirl.STOP_CAP and info["n_iters"] == 300
    # Near a bounded optimum the sufficient-increase test (and the restart test) is decided by rounding: the
    # oracle then exhausts its ladder and takes the smallest step, the kernel allows a rounding slack and takes a
    # larger one, so both hover within ~1e-8 of the optimum without being the same iterate.
    tol = 1e-6 if (bounded and (scale > 1 or accelerate)) else 1e-9
    scale_theta = max(1.0, np.abs(theta_ref).max())
    np.testing.assert_allclose(res.theta, theta_ref, rtol=tol, atol=tol * scale_theta)
    theta_half_ref = reirl_ref.reirl(f_hat, F, eps, 1.0, 128, 12, accelerate=accelerate)  # 128 <= 300/2 < 256
    np.testing.assert_allclose(res.theta_half, theta_half_ref, rtol=tol, atol=tol * scale_theta)
    assert int(res.nonfinite_steps) == 0
    np.testing.assert_allclose(
        res.grad_norm, reirl_ref.prox_grad_norm(res.theta, f_hat, F, eps, float(res.step)), rtol=1e-6, atol=1e-12
    )
    if bounded:
        assert info["prox_grad_norm"] < 1e-5 and float(res.grad_norm) < 1e-5
        if scale == 10.0:
            assert float(res.step) < 0.1  # backtracking was exercised
    else:
        assert np.linalg.norm(theta_ref) > 10.0 and float(res.grad_norm) > 0.1


@pytest.mark.parametrize("accelerate", [False, True])
@pytest.mark.parametrize("scale,bounded,eps", PROBLEMS)
def test_reirl__stopping_rules_match_reference(x64, scale, bounded, eps, accelerate):
    """The default stopping rules stop at the oracle's iteration for the oracle's reason: the gradient mapping on a
    bounded dual, the direction on an unbounded one."""
    f_hat, F = _problem(scale=scale, bounded=bounded)
    rules = dict(tol=reirl.TOL, direction_tol=reirl.DIRECTION_TOL, window=reirl.WINDOW)
    res = _reirl(f_hat, F, reirl.REIRLHyper(eps, 1.0),
                 reirl.REIRLStatic(n_iters=5000, max_backtracks=12, accelerate=accelerate, **rules))
    theta_ref, info = reirl_ref.reirl(f_hat, F, eps, 1.0, 5000, 12, return_info=True, accelerate=accelerate, **rules)
    assert int(res.n_iters) == info["n_iters"] < 5000
    assert reirl.STOP_REASONS[int(res.stop_reason)] == info["stop_reason"]
    assert info["stop_reason"] == ("gradient" if bounded else "direction")
    np.testing.assert_allclose(res.theta, theta_ref, rtol=1e-6, atol=1e-6 * max(1.0, np.abs(theta_ref).max()))


@pytest.mark.parametrize("scale,bounded,eps", PROBLEMS)
def test_reirl__stopped_result_is_close_to_a_tight_solve(x64, scale, bounded, eps):
    """At the default tolerances the result is that of a solve to a 1e-10 gradient tolerance (bounded) or of 20x as
    many iterations (unbounded: the direction), with the same argmax."""
    f_hat, F = _problem(scale=scale, bounded=bounded)
    res = _reirl(f_hat, F, reirl.REIRLHyper(eps, 1.0), reirl.REIRLStatic(n_iters=5000, max_backtracks=12))
    if bounded:
        tight = reirl_ref.reirl(f_hat, F, eps, 1.0, 20000, 12, tol=1e-10, accelerate=True)
        np.testing.assert_allclose(res.theta, tight, atol=1e-3 * max(1.0, np.abs(tight).max()))
    else:
        tight = reirl_ref.reirl(f_hat, F, eps, 1.0, 20 * int(res.n_iters), 12, accelerate=True)
        u = np.asarray(res.theta) / np.linalg.norm(res.theta)
        np.testing.assert_allclose(u, tight / np.linalg.norm(tight), atol=2e-3)
    assert int(np.argmax(res.theta)) == int(np.argmax(tight))


def test_reirl__acceleration_needs_fewer_iterations_where_conditioning_is_poor(x64):
    """Features on scales from 0.1 to 10 (curvatures 1e4 apart), a bounded dual: plain proximal gradient reaches the
    gradient tolerance after ~1500 iterations, FISTA with restart after ~140, at the same maximiser."""
    rng = np.random.default_rng(0)
    F = rng.uniform(0, 3, (N, K)) * np.array([10, 10, 3, 1, 0.3, 0.1])
    f_hat = F[: N // 4].mean(0)
    fast = _reirl(f_hat, F, reirl.REIRLHyper(0.05, 1.0), reirl.REIRLStatic(n_iters=5000, max_backtracks=12))
    slow = _reirl(f_hat, F, reirl.REIRLHyper(0.05, 1.0),
                  reirl.REIRLStatic(n_iters=5000, max_backtracks=12, accelerate=False))
    assert int(fast.stop_reason) == int(slow.stop_reason) == reirl.STOP_GRADIENT
    assert int(slow.n_iters) > 5 * int(fast.n_iters)
    # The same maximiser up to what a gradient tolerance leaves along the flattest direction (curvature ~0.01 here).
    np.testing.assert_allclose(fast.theta, slow.theta, atol=5e-2 * np.abs(slow.theta).max())


def test_reirl__cap_and_theta_half(x64):
    """n_iters caps the iterations; theta_half is the iterate at the largest power of two <= half of them (theta_0
    after one iteration)."""
    f_hat, F = _problem(scale=10.0, bounded=False)
    for n in (1, 2, 3, 40, 64):
        res = _reirl(f_hat, F, reirl.REIRLHyper(0.5, 1.0), reirl.REIRLStatic(n_iters=n, max_backtracks=12))
        assert int(res.n_iters) == n and int(res.stop_reason) == reirl.STOP_CAP
        half = reirl_ref.reirl(f_hat, F, 0.5, 1.0, {1: 0, 2: 1, 3: 1, 40: 16, 64: 32}[n], 12, accelerate=True)
        np.testing.assert_allclose(res.theta_half, half, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("chunk", [3, 16])
def test_reirl__chunked_line_search_is_the_same_ladder(x64, chunk):
    """Away from the optimum, evaluating the halvings `chunk` at a time accepts the same steps bit for bit. (Near a
    bounded optimum the acceptance is decided by rounding, and a [chunk, K] product rounds differently from a
    [1, K] one: after 300 iterations here the two differ by ~1e-8, both at the optimum.)"""
    f_hat, F = _problem(seed=1, scale=10.0)
    base = _reirl(f_hat, F, reirl.REIRLHyper(0.05, 1.0),
                  reirl.REIRLStatic(n_iters=8, max_backtracks=12, ladder_chunk=1, **OFF))
    res = _reirl(f_hat, F, reirl.REIRLHyper(0.05, 1.0),
                 reirl.REIRLStatic(n_iters=8, max_backtracks=12, ladder_chunk=chunk, **OFF))
    assert float(base.step) < 0.1  # it backtracked
    np.testing.assert_array_equal(res.theta, base.theta)
    np.testing.assert_array_equal(res.step, base.step)


def test_reirl__float32_close_to_reference():
    f_hat, F = _problem(seed=2)
    res = _reirl(f_hat.astype(np.float32), F.astype(np.float32), reirl.REIRLHyper(np.float32(0.05), np.float32(1.0)),
                 reirl.REIRLStatic(n_iters=300, max_backtracks=12, accelerate=False, **OFF))
    assert res.theta.dtype == jnp.float32
    theta_ref = reirl_ref.reirl(f_hat.astype(np.float32), F.astype(np.float32), 0.05, 1.0, 300, 12)
    np.testing.assert_allclose(res.theta, theta_ref, rtol=0, atol=1e-3 * max(1.0, np.abs(theta_ref).max()))
    # With the default stopping rules, accelerated, it stops at the float32 rounding floor of the dual (the gradient
    # mapping G where t G^2 / 2 is the rounding of s, G ~ 3e-3 here): theta is within G / curvature of the float64
    # maximiser, with its signs and its argmax.
    res = _reirl(f_hat.astype(np.float32), F.astype(np.float32), reirl.REIRLHyper(np.float32(0.05), np.float32(1.0)),
                 reirl.REIRLStatic(n_iters=1000, max_backtracks=12))
    assert int(res.n_iters) < 300 and int(res.stop_reason) == reirl.STOP_GRADIENT
    theta_ref = reirl_ref.reirl(f_hat, F, 0.05, 1.0, 20000, 12, tol=1e-10, accelerate=True)
    np.testing.assert_allclose(res.theta, theta_ref, rtol=0, atol=1e-2 * max(1.0, np.abs(theta_ref).max()))
    assert int(np.argmax(res.theta)) == int(np.argmax(theta_ref))
    np.testing.assert_array_equal(np.sign(res.theta), np.sign(theta_ref))


def test_reirl__smooth_dual_and_grad(x64):
    f_hat, F = _problem(seed=3)
    vc, _, _ = _visits(seed=3)
    dense_vc = np.asarray(jax.jit(mdp.discounted_visit_counts, static_argnums=1)(vc.states, 9, np.float64(0.9)))
    f_hat_vc = dense_vc[:20].mean(0) + 0.01
    rng = np.random.default_rng(4)
    dual = jax.jit(reirl.smooth_dual)
    grad = jax.jit(reirl.smooth_grad)
    autodiff = jax.jit(jax.grad(reirl.smooth_dual))
    for theta in rng.normal(0, 2.0, (3, K)):
        np.testing.assert_allclose(dual(theta, f_hat, F), reirl_ref.smooth_dual(theta, f_hat, F), rtol=1e-12)
        np.testing.assert_allclose(grad(theta, f_hat, F), reirl_ref.smooth_grad(theta, f_hat, F), rtol=1e-11,
                                   atol=1e-12)
        np.testing.assert_allclose(grad(theta, f_hat, F), autodiff(theta, f_hat, F), rtol=1e-11, atol=1e-12)
    for theta in rng.normal(0, 2.0, (3, 9)):
        np.testing.assert_allclose(dual(theta, f_hat_vc, vc), reirl_ref.smooth_dual(theta, f_hat_vc, dense_vc),
                                   rtol=1e-12)
        np.testing.assert_allclose(grad(theta, f_hat_vc, vc), autodiff(theta, f_hat_vc, vc), rtol=1e-11, atol=1e-12)
    # large |F theta| does not overflow (logsumexp)
    big = 1e4 * np.ones(K)
    assert np.isfinite(float(dual(big, f_hat, F))) and np.all(np.isfinite(grad(big, f_hat, F)))


def test_reirl__soft_threshold():
    z = jnp.array([-3.0, -0.5, 0.0, 0.2, 0.5, 2.0])
    np.testing.assert_allclose(reirl.soft_threshold(z, 0.5), [-2.5, 0.0, 0.0, 0.0, 0.0, 1.5])


# ---------------------------------------------------------------- implicit one-hot counts


def test_reirl__visit_counts_equal_the_dense_path(x64):
    vc, states, discount = _visits(seed=5)
    n_states = 9
    dense = np.zeros((N, n_states))
    for i in range(N):
        for t in range(states.shape[1]):
            dense[i, states[i, t]] += discount[t]
    assert np.all(dense[:, -1] == 0)
    rng = np.random.default_rng(6)
    theta = rng.normal(size=n_states)
    thetas = rng.normal(size=(4, n_states))
    p = rng.dirichlet(np.ones(N))
    assert reirl.n_rows(vc) == N and reirl.n_rows(dense) == N
    assert reirl.counts_dtype(vc) == jnp.float64
    np.testing.assert_allclose(reirl.apply(vc, theta), dense @ theta, rtol=1e-12)
    np.testing.assert_allclose(reirl.apply(vc, thetas), thetas @ dense.T, rtol=1e-12)  # a batch of candidates
    np.testing.assert_allclose(reirl.apply(dense, thetas), thetas @ dense.T, rtol=1e-12)
    np.testing.assert_allclose(reirl.apply_transpose(vc, p, n_states), p @ dense, rtol=1e-12)
    np.testing.assert_allclose(reirl.apply_transpose(dense, p, n_states), p @ dense, rtol=1e-12)
    np.testing.assert_allclose(reirl.mean_counts(vc, n_states), dense.mean(0), rtol=1e-12)
    np.testing.assert_allclose(reirl.mean_counts(dense, n_states), dense.mean(0), rtol=1e-12)
    # a whole REIRL run, bounded (f_hat inside the hull) and unbounded (mass on a state no sample visits)
    for f_hat in (dense[:15].mean(0), dense[:15].mean(0) + 0.3 * np.eye(n_states)[-1]):
        r_vc = _reirl(f_hat, vc, reirl.REIRLHyper(0.05, 1.0), reirl.REIRLStatic(n_iters=200, max_backtracks=12))
        r_dense = _reirl(f_hat, dense, reirl.REIRLHyper(0.05, 1.0), reirl.REIRLStatic(n_iters=200, max_backtracks=12))
        for a, b in zip(r_vc, r_dense, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)
        ref, info = reirl_ref.reirl(f_hat, dense, 0.05, 1.0, 200, 12, return_info=True, tol=reirl.TOL,
                                    direction_tol=reirl.DIRECTION_TOL, accelerate=True)
        assert int(r_vc.n_iters) == info["n_iters"]
        np.testing.assert_allclose(r_vc.theta, ref, rtol=1e-8, atol=1e-9)


# ---------------------------------------------------------------- the dual's behaviour


def test_reirl__dual_increases_along_iterations(x64):
    """Plain prox-gradient ascent with a sufficient-increase line search never decreases the full dual
    g = s - eps|theta|_1, and on a bounded case it converges to a point where the prox-gradient residual vanishes."""
    f_hat, F = _problem(seed=7, scale=4.0)
    eps = 0.05
    duals = [reirl_ref.dual(np.zeros(K), f_hat, F, eps)]
    for n_iters in (8, 300):  # theta_half gives the iterates 4 and 128 too
        res = _reirl(f_hat, F, reirl.REIRLHyper(eps, 1.0),
                     reirl.REIRLStatic(n_iters=n_iters, max_backtracks=12, accelerate=False, **OFF))
        duals.append(reirl_ref.dual(np.asarray(res.theta_half), f_hat, F, eps))
        duals.append(reirl_ref.dual(np.asarray(res.theta), f_hat, F, eps))
    assert duals[1] > duals[0]
    assert np.all(np.diff(duals) >= -1e-12), duals
    assert duals[-1] - duals[0] > 1e-3  # it did climb
    assert float(res.grad_norm) < 1e-6


def test_reirl__large_eps_gives_theta_zero(x64):
    f_hat, F = _problem(seed=8)
    g0 = float(np.abs(f_hat - F.mean(0)).max())  # the gradient at theta = 0
    res = _reirl(f_hat, F, reirl.REIRLHyper(1.01 * g0, 1.0), reirl.REIRLStatic(n_iters=300, max_backtracks=12))
    np.testing.assert_array_equal(res.theta, 0.0)
    np.testing.assert_array_equal(res.theta_half, 0.0)
    assert float(res.grad_norm) == 0.0
    # just below the threshold theta moves off 0
    res = _reirl(f_hat, F, reirl.REIRLHyper(0.9 * g0, 1.0), reirl.REIRLStatic(n_iters=300, max_backtracks=12))
    assert np.abs(np.asarray(res.theta)).max() > 0.0


def test_reirl__overflowing_candidates_are_refused_and_counted():
    """An unbounded dual and an absurd t0 near the float32 maximum: candidates whose F theta overflows are refused,
    the iterate stays finite, and the refusals are counted."""
    f_hat, F = _problem(seed=9, bounded=False)
    f_hat, F = f_hat.astype(np.float32), F.astype(np.float32)
    res = _reirl(f_hat, F, reirl.REIRLHyper(np.float32(0.05), np.float32(3e38)),
                 reirl.REIRLStatic(n_iters=300, max_backtracks=12, **OFF))
    assert np.all(np.isfinite(np.asarray(res.theta)))
    assert int(res.nonfinite_steps) > 0
    # a sane t0 on the same problem never overflows
    res = _reirl(f_hat, F, reirl.REIRLHyper(np.float32(0.05), np.float32(1.0)),
                 reirl.REIRLStatic(n_iters=300, max_backtracks=12, **OFF))
    assert int(res.nonfinite_steps) == 0 and np.isfinite(float(res.grad_norm))
    # with the stopping rules an unbounded dual ends on its direction (not on the rounding of its growing dual)
    res = _reirl(f_hat, F, reirl.REIRLHyper(np.float32(0.05), np.float32(1.0)),
                 reirl.REIRLStatic(n_iters=1000, max_backtracks=12))
    assert int(res.stop_reason) == reirl.STOP_DIRECTION
