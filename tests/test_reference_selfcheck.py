"""Self-checks of the float64 NumPy oracles in reference/ against closed forms, numerical integrals,
finite differences and pymdptoolbox, so that a disagreement with a JAX kernel points at the kernel."""

import numpy as np
import pytest
from scipy.optimize import minimize

from reference import grid_ref, lscde_ref, mdp_ref, reirl_ref

GAMMA = 0.98


# ---------------------------------------------------------------- mdp_ref


def test_grid_next_state_layout():
    ns, stay = mdp_ref.grid_next_state((15, 15))
    assert ns.shape == (225, 9) and stay == 4
    ns3, stay3 = mdp_ref.grid_next_state((15, 15, 15))
    assert ns3.shape == (3375, 27) and stay3 == 13
    coords = mdp_ref.grid_coords((15, 15))
    assert np.array_equal(ns[:, stay], np.arange(225))
    # C order: state index = 15 (x - 1) + (y - 1); action (-1, -1) is index 0
    s = mdp_ref.grid_index((15, 15), (3, 9))
    assert s == 15 * 2 + 8 and tuple(coords[ns[s, 0]]) == (2, 8)
    corner = mdp_ref.grid_index((15, 15), (1, 1))
    assert ns[corner, 0] == corner  # clipped at the border


@pytest.mark.parametrize("shape,goal", [((15, 15), (7, 7)), ((15, 15), (12, 12)), ((6, 5, 4), (2, 5, 4))])
def test_value_iteration_matches_closed_form(shape, goal):
    ns, _ = mdp_ref.grid_next_state(shape)
    r = mdp_ref.onehot_reward(ns.shape[0], mdp_ref.grid_index(shape, goal))
    V, res = mdp_ref.value_iteration(ns, r, GAMMA, 1000, return_residual=True)
    V_cf = mdp_ref.grid_value_closed_form(shape, goal, GAMMA)
    assert res < 2e-9
    np.testing.assert_allclose(
        V, V_cf, rtol=0, atol=1e-7
    )  # gamma^1000 / (1 - gamma) = 8.4e-8 short of the limit


def test_value_iteration_policy_vs_mdptoolbox():
    out = mdp_ref.mdptoolbox_check((15, 15), (7, 7), GAMMA)
    assert out["policy_in_tied_set"]
    assert out["value_of_policy_err"] < 1e-6
    assert out["shift_span"] < 1e-9  # the toolbox's early stop leaves V short of the limit by a constant only


def test_greedy_tie_break_and_exact_evaluation():
    shape, goal = (15, 15), (12, 4)
    ns, stay = mdp_ref.grid_next_state(shape)
    g = mdp_ref.grid_index(shape, goal)
    r = mdp_ref.onehot_reward(ns.shape[0], g)
    # a constant value ties every action: the stay action must win everywhere
    assert np.all(mdp_ref.greedy_policy(ns, np.ones(ns.shape[0]), stay) == stay)
    V = mdp_ref.value_iteration(ns, r, GAMMA, 1000)
    pi = mdp_ref.greedy_policy(ns, V, stay)
    assert pi[g] == stay
    np.testing.assert_allclose(mdp_ref.evaluate_policy(ns, pi, r, GAMMA), V, atol=1e-6)
    # elsewhere the lowest tied index wins: from (12, 10) the moves (-1, -1), (0, -1), (+1, -1) are optimal
    assert pi[mdp_ref.grid_index(shape, (12, 10))] == 0
    # from (1, 1), (+1, -1) is clipped to (+1, 0) and ties with it and with (+1, +1): index 6 wins
    assert pi[mdp_ref.grid_index(shape, (1, 1))] == 6


def test_policy_losses():
    shape = (15, 15)
    ns, stay = mdp_ref.grid_next_state(shape)
    g = int(mdp_ref.grid_index(shape, (7, 7)))
    h = int(mdp_ref.grid_index(shape, (3, 12)))
    assert mdp_ref.policy_loss(ns, g, g, GAMMA, 1000) == 0.0
    l_h = mdp_ref.policy_loss(ns, g, h, GAMMA, 1000)
    vbar = lambda s: GAMMA ** np.abs(mdp_ref.grid_coords(shape) - mdp_ref.grid_coords(shape)[s]).max(1)  # noqa: E731
    np.testing.assert_allclose(l_h, np.abs(vbar(g) - vbar(h)).mean(), atol=1e-8)
    cache = {}
    np.testing.assert_allclose(mdp_ref.policy_loss(ns, g, [g, h], GAMMA, 1000, cache), l_h / 2, atol=1e-12)
    assert set(cache) == {g, h}
    r = mdp_ref.onehot_reward(225, g)
    assert mdp_ref.policy_loss_classic(ns, g, r, stay, GAMMA, 1000) < 1e-8
    # a constant reward: greedy stays put everywhere, so only the goal itself collects reward
    V = mdp_ref.grid_value_closed_form(shape, g, GAMMA)
    expect = (V.sum() - V[g]) / 225 / V.max()
    np.testing.assert_allclose(
        mdp_ref.policy_loss_classic(ns, g, np.zeros(225), stay, GAMMA, 1000), expect, atol=1e-8
    )


# ---------------------------------------------------------------- lscde_ref


def _toy(n=200, seed=0, noise=0.3):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2, 2, size=(n, 1))
    y = x + noise * rng.standard_normal((n, 1))
    return x, y


def test_design_matches_numerical_integral():
    x, y = _toy(40)
    u, v, sigma = x[:7], y[:7], 0.6
    H, h = lscde_ref.design(x, y, u, v, sigma)
    grid = np.linspace(-8, 8, 4001)[:, None]
    dy = grid[1, 0] - grid[0, 0]
    H_num = np.zeros_like(H)
    for xi in x:
        phi = lscde_ref.basis(np.repeat(xi[None], len(grid), 0), grid, u, v, sigma)  # [G, b]
        H_num += phi.T @ phi * dy
    np.testing.assert_allclose(H, H_num / len(x), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(h, lscde_ref.basis(x, y, u, v, sigma).mean(0), rtol=1e-12)
    assert np.allclose(H, H.T)


def test_density_integrates_to_one_and_eq7_mean():
    x, y = _toy()
    alpha = lscde_ref.fit(x, y, x[:50], y[:50], 0.5, 0.1)
    assert (alpha >= 0).all() and (alpha > 0).any()
    grid = np.linspace(-9, 9, 6001)[:, None]
    dy = grid[1, 0] - grid[0, 0]
    for x0 in (-1.5, 0.0, 0.7, 1.9):
        xs = np.full((len(grid), 1), x0)
        p = lscde_ref.density(xs, grid, x[:50], y[:50], alpha, 0.5)
        np.testing.assert_allclose(p.sum() * dy, 1.0, atol=1e-9)
        m = lscde_ref.conditional_mean(np.array([[x0]]), x[:50], y[:50], alpha, 0.5)[0, 0]
        np.testing.assert_allclose(m, (grid[:, 0] * p).sum() * dy, atol=1e-9)


def test_density_2d_normalises():
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 3, size=(60, 3))
    y = x[:, :2] + 0.2 * rng.standard_normal((60, 2))
    u, v, sigma = x[:20], y[:20], 0.8
    alpha = lscde_ref.fit(x, y, u, v, sigma, 0.05)
    g = np.linspace(-6, 9, 301)
    yy = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    p = lscde_ref.density(np.repeat(x[3:4], len(yy), 0), yy, u, v, alpha, sigma)
    np.testing.assert_allclose(p.sum() * (g[1] - g[0]) ** 2, 1.0, atol=1e-8)


def test_cv_recovers_linear_conditional_mean():
    x, y = _toy(300, seed=2, noise=0.3)
    fold_ids = np.arange(300) % 5
    centre_idx = np.random.default_rng(3).choice(300, 100, replace=False)
    sg, lg = np.logspace(-1.5, 1.5, 9), np.logspace(-3, 1, 9)
    mod = lscde_ref.fit_cv(x, y, fold_ids, centre_idx, sg, lg, 5)
    assert mod["scores"].shape == (9, 9) and np.isfinite(mod["scores"]).all()
    i, j = np.unravel_index(np.argmin(mod["scores"]), (9, 9))
    assert (mod["sigma"], mod["lam"]) == (sg[i], lg[j])
    xt = np.linspace(-1.5, 1.5, 13)[:, None]
    m = lscde_ref.conditional_mean(xt, mod["u"], mod["v"], mod["alpha"], mod["sigma"])
    err = np.abs(m - xt)
    assert err.max() < 0.3 and err.mean() < 0.12  # noise sd 0.3, 300 samples: seeds 2-5 gave max 0.12-0.20
    # the masked variant drops held-out centres and still gives a finite, different score table
    s2, l2, sc2 = lscde_ref.cross_validate(x, y, fold_ids, centre_idx, sg, lg, 5, mask_heldout_centres=True)
    assert np.isfinite(sc2).all() and not np.allclose(sc2, mod["scores"])


def test_cv_score_floor_when_normaliser_vanishes():
    x, y = _toy(20)
    zero = np.zeros(5)
    p = lscde_ref.density(x, y, x[:5], y[:5], zero, 0.5)
    assert np.array_equal(p, np.zeros(20))
    assert lscde_ref.cv_score(x, y, x[:5], y[:5], zero, 0.5) == pytest.approx(-np.log(2.2e-16))


def test_conditional_mean_fallback_and_density_over_states():
    u = np.array([[0.0], [1.0], [5.0]])
    v = np.array([[10.0], [11.0], [15.0]])
    alpha = np.array([1.0, 0.0, 2.0])
    # far from every centre at a tiny width, the literal formula is 0/0: nearest centre with alpha > 0
    m, fb = lscde_ref.conditional_mean(np.array([[1.2], [40.0]]), u, v, alpha, 0.01, return_fallback=True)
    assert fb.tolist() == [True, True] and m[:, 0].tolist() == [10.0, 15.0]
    m, fb = lscde_ref.conditional_mean(np.array([[2.0]]), u, v, np.zeros(3), 1.0, return_fallback=True)
    assert fb[0] and m[0, 0] == 11.0  # all alpha 0: nearest centre of all
    x, y = _toy(100, noise=0.2)
    states = np.linspace(-3, 3, 13)[:, None]
    alpha = lscde_ref.fit(x, y, x[:30], y[:30], 0.5, 0.1)
    q = lscde_ref.density_over_states(x[:4], x[:30], y[:30], alpha, 0.5, states)
    assert q.shape == (4, 13)
    np.testing.assert_allclose(q.sum(1), 1.0)
    p = lscde_ref.density(np.repeat(x[:1], 13, 0), states, x[:30], y[:30], alpha, 0.5)
    np.testing.assert_allclose(q[0], p / p.sum(), rtol=1e-12)
    assert lscde_ref.density_over_states(x[0], x[:30], y[:30], alpha, 0.5, states).shape == (13,)


# ---------------------------------------------------------------- reirl_ref


def _reirl_problem(seed=0, N=300, K=12):
    rng = np.random.default_rng(seed)
    F = rng.gamma(2.0, 1.0, size=(N, K))
    w = rng.dirichlet(np.ones(N))
    return F, w @ F  # f_hat strictly inside the hull of the rows of F


def test_reirl_gradient_matches_finite_differences():
    F, f_hat = _reirl_problem()
    theta = np.random.default_rng(1).normal(0, 0.3, F.shape[1])
    g = reirl_ref.smooth_grad(theta, f_hat, F)
    h = 1e-6
    fd = np.array(
        [
            (reirl_ref.smooth_dual(theta + h * e, f_hat, F) - reirl_ref.smooth_dual(theta - h * e, f_hat, F))
            / (2 * h)
            for e in np.eye(F.shape[1])
        ]
    )
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)
    # s(theta) = theta.f_hat - log mean_i exp(F_i theta), the literal form
    lit = theta @ f_hat - np.log(np.mean(np.exp(F @ theta)))
    assert reirl_ref.smooth_dual(theta, f_hat, F) == pytest.approx(lit, rel=1e-12)


def test_reirl_converges_inside_hull():
    F, f_hat = _reirl_problem()
    eps = 0.05
    theta, info = reirl_ref.reirl(f_hat, F, eps, 1.0, 1500, 12, return_info=True)
    assert info["prox_grad_norm"] < 1e-7
    # the same optimum from L-BFGS-B on the split form theta = p - q, p, q >= 0 (smooth and bound-constrained)
    K = F.shape[1]

    def obj(w):
        th = w[:K] - w[K:]
        gr = reirl_ref.smooth_grad(th, f_hat, F)
        return -reirl_ref.dual(th, f_hat, F, eps), np.concatenate([-gr + eps, gr + eps])

    res = minimize(
        obj,
        np.zeros(2 * K),
        jac=True,
        method="L-BFGS-B",
        bounds=[(0, None)] * (2 * K),
        options=dict(maxiter=5000, ftol=1e-15, gtol=1e-11),
    )
    assert reirl_ref.dual(theta, f_hat, F, eps) >= -res.fun - 1e-9
    np.testing.assert_allclose(theta, res.x[:K] - res.x[K:], atol=1e-4)


def test_reirl_large_margin_gives_zero_and_step_never_grows():
    F, f_hat = _reirl_problem(seed=3)
    g0 = np.abs(reirl_ref.smooth_grad(np.zeros(F.shape[1]), f_hat, F)).max()
    assert np.array_equal(reirl_ref.reirl(f_hat, F, 1.01 * g0, 1.0, 50, 12), np.zeros(F.shape[1]))
    # f_hat outside the hull: the dual is unbounded, |theta| grows linearly, nothing overflows
    f_out = F.max(0) + 1.0
    th1 = reirl_ref.reirl(f_out, F, 0.05, 1.0, 100, 12)
    th2 = reirl_ref.reirl(f_out, F, 0.05, 1.0, 200, 12)
    assert np.isfinite(th2).all() and 1.5 < np.linalg.norm(th2) / np.linalg.norm(th1) < 2.5


# ---------------------------------------------------------------- grid_ref


def test_grid_helpers():
    rng = np.random.default_rng(0)
    counts = grid_ref.discounted_counts(np.array([[0, 0, 3], [5, 6, 7]]), 9, 0.5)
    np.testing.assert_allclose(counts[0, [0, 3]], [1.5, 0.25])
    np.testing.assert_allclose(counts.sum(1), 1.75)
    assert grid_ref.nearest_agent_state(np.array([[0.2, 16.0], [7.4, 6.6]])).tolist() == [14, 15 * 6 + 6]
    # optimal expert demos with uniform ties reach the goal in Chebyshev-distance steps and stay
    ns, _, coords = grid_ref._grid(grid_ref.EXPERT_SHAPE)
    tied = grid_ref._optimal_ties(grid_ref.EXPERT_SHAPE, (12, 12, 3), GAMMA, 1000, 1e-5)
    starts = rng.integers(ns.shape[0], size=30)
    traj = grid_ref.rollout(rng, ns, starts, 50, tied)
    d = np.abs(coords[traj] - np.array([12, 12, 3])).max(-1)  # [M, H]
    assert np.all(d[:, 0] == np.abs(coords[starts] - [12, 12, 3]).max(-1))
    assert np.all(np.diff(d, axis=1) == np.where(d[:, :-1] > 0, -1, 0))
    x, y = grid_ref.paired_samples(rng, 100)
    assert np.array_equal(x[:, :2], y) and set(np.unique(x[:, 2])) <= set(range(1, 16))


def test_run_one_smoke():
    st = grid_ref.Settings(reirl_iters=200, n_samples=300)
    out = grid_ref.run_one(np.random.default_rng(0), (12, 12, 12), 50, st, methods=("Proposed", "Optimal"))
    assert out["methods"]["Optimal"]["policy_loss"] == 0.0
    assert out["methods"]["Optimal"]["terminal"] == (12.0, 12.0)
    assert 0.0 <= out["policy_loss"] < 20.0
    assert out["sigma"] in st.sigma_grid and out["lam"] in st.lambda_grid


def test_run_one__reports_the_reirl_work_it_did(monkeypatch):
    """Each method's ``reirl_iters`` and ``reirl_candidates`` are the iterations REIRL ran and the soft-thresholded
    line-search candidates it evaluated (the bench's floor notes read them): counted here by watching the calls."""
    calls = {"soft_threshold": 0, "prox_grad_norm": 0}
    st, pgn = reirl_ref.soft_threshold, reirl_ref.prox_grad_norm

    def counting_st(z, tau):
        calls["soft_threshold"] += 1
        return st(z, tau)

    def counting_pgn(*args, **kwargs):
        calls["prox_grad_norm"] += 1  # the reported residuals: one soft-threshold each, not a candidate
        return pgn(*args, **kwargs)

    monkeypatch.setattr(reirl_ref, "soft_threshold", counting_st)
    monkeypatch.setattr(reirl_ref, "prox_grad_norm", counting_pgn)
    st_ = grid_ref.Settings(reirl_iters=40, n_samples=200, reirl_step=4.0)  # a long first step: some backtracking
    out = grid_ref.run_one(np.random.default_rng(3), (12, 12, 3), 40, st_, methods=("Proposed", "Random"))
    work = out["methods"]
    assert [m["reirl_iters"] for m in work.values()] == [40, 40]  # no stopping rule: the fixed count
    assert sum(m["reirl_candidates"] for m in work.values()) == calls["soft_threshold"] - calls["prox_grad_norm"]
    assert all(m["reirl_candidates"] >= m["reirl_iters"] for m in work.values())
    assert sum(m["reirl_candidates"] for m in work.values()) > 80, "the line search backtracked somewhere"
