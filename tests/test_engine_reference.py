"""The engine end to end against the float64 NumPy references, one repetition of a small grid.

``run_batch`` runs Algorithm 1 in float64; the test takes the engine's own inputs (the paired samples, the kernel
centres, the expert and baseline demonstrations and REIRL's sampled trajectories, drawn from the repetition's
named keys through the Domain's functions) and runs them through ``reference/`` alone: LSCDE's
cross-validation and eq. 7 (``lscde_ref``), the feature expectations, REIRL solved to convergence
(``reirl_ref``), value iteration and the policy losses (``mdp_ref``). It then compares, per condition and
method, what the converged problem determines:

* the LSCDE choice of (sigma, lambda);
* where the REIRL dual is bounded (its maximiser is finite: the reference's proximal-gradient residual reaches
  rounding level), theta itself and the dual's value;
* where it is not (the demonstrations' feature expectation lies outside the sampled trajectories' reach by more
  than epsilon, so theta grows without bound along a direction), the state of highest estimated reward, which
  that direction fixes, and what follows from it: the policy loss and Table II's terminal state.

Every metric is also recomputed from the engine's own theta by the references (value iteration, greedy policy,
exact policy evaluation, the greedy rollout), for every method, not only Optimal.

The demonstrations themselves are checked against the references' optimal policies: each expert step is an
optimal move for its condition's goal, each Optimal baseline step an optimal agent move, and the Random baseline
takes non-optimal moves.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal import config
from jaxal.core import lscde
from jaxal.core.keys import repetition_keys, repetition_subkeys
from jaxal.domains import grid3d2d
from jaxal.engine.batch import run_batch
from reference import grid_ref, lscde_ref, mdp_ref, reirl_ref
from tests.conftest import tiny_grid_dict

# Value iteration converged on the 5x5 grid (gamma^2000 ~ 3e-18), so the engine's and the references' values do
# not depend on how either stops iterating.
VI_SWEEPS = 2000
# REIRL iterations of the engine: enough for the bounded instances to reach rounding level and for the
# unbounded ones to have settled on their direction (|theta| in the thousands).
ENGINE_ITERS = 1000
# The engine's stopping tolerances: tight, so bounded duals run to rounding level (neither the gradient rule nor
# the direction rule stops them early) and theta can be compared with the reference's. At the defaults the dual's
# value agrees to 1e-9 but theta, on a dual flat to second order, only to ~1e-4; tests/test_reirl.py holds the
# default stopping rules against the float64 reference.
ENGINE_TOL = 1e-12
REF_ITERS = 4000
TIE_RTOL = 1e-6  # jaxal.core.metrics.ARGMAX_RTOL: states within this of max R_hat tie


@pytest.fixture(scope="module")
def engine():
    """One float64 repetition of the tiny grid through ``run_batch``, with the engine's inputs re-drawn."""
    with jax.enable_x64(True):
        s = config.load(tiny_grid_dict(**{"experiment.n_reps": 1, "experiment.x64": True,
                                          "reirl.n_iters": ENGINE_ITERS, "reirl.tol": ENGINE_TOL,
                                          "reirl.direction_tol": ENGINE_TOL, "vi.n_sweeps": VI_SWEEPS}))
        dom = grid3d2d.build(s)
        res = run_batch(dom, s, config.hypers(s, np.float64))
        k = repetition_subkeys(repetition_keys(s.experiment.seed, 1)[0])
        p = dom.params
        n = s.domain.n_paired
        x, y = dom.paired_samples(p, k.pairs, n)
        centre_idx, _ = lscde.choose_centres(k.centres, jnp.ones(n), min(s.lscde.n_kernels, n))
        k_opt, k_rand = jax.random.split(k.baselines)
        n_cond = len(dom.condition_labels)
        inputs = dict(
            x=np.asarray(x, np.float64), y=np.asarray(y, np.float64), centre_idx=np.asarray(centre_idx),
            samples=np.asarray(dom.reirl_samples(p, k.samples)),
            expert=[np.asarray(dom.expert_demos(p, k.demos, c), np.float64) for c in range(n_cond)],
            optimal=[np.asarray(dom.agent_demos(p, k_opt, c, "optimal")) for c in range(n_cond)],
            random=[np.asarray(dom.agent_demos(p, k_rand, c, "random")) for c in range(n_cond)],
        )
    return s, res, inputs


def _grid(s):
    exp_next, _ = mdp_ref.grid_next_state(s.domain.expert_shape)
    ag_next, stay = mdp_ref.grid_next_state(s.domain.agent_shape)
    return exp_next, ag_next, stay, mdp_ref.grid_coords(s.domain.expert_shape), mdp_ref.grid_coords(
        s.domain.agent_shape).astype(np.float64)


def _nearest(points, coords):
    """Index of the agent state nearest to each point (the first on a tie, as an argmin)."""
    return np.argmin(lscde_ref.sqdist(points, coords), axis=1)


def _counts(states, n_states, gamma):
    return grid_ref.discounted_counts(np.asarray(states).reshape(-1, np.asarray(states).shape[-1]), n_states, gamma)


def reference_f_hats(s, inputs, c, model):
    """f_hat [S] of every method for condition c, from the engine's demonstrations (float64, references only)."""
    _, ag_next, _, _, ag_coords = _grid(s)
    S, g = ag_next.shape[0], s.reirl.gamma
    X = inputs["expert"][c]
    M, H, dx = X.shape
    flat = X.reshape(-1, dx)
    out = {}
    m_x = lscde_ref.conditional_mean(flat, model["u"], model["v"], model["alpha"], model["sigma"])
    out["Proposed"] = _counts(_nearest(m_x, ag_coords).reshape(M, H), S, g).mean(axis=0)
    q = lscde_ref.density_over_states(flat, model["u"], model["v"], model["alpha"], model["sigma"], ag_coords)
    out["Proposed (density)"] = (np.tile(g ** np.arange(H), M)[:, None] * q).sum(axis=0) / M
    x, y = inputs["x"], inputs["y"]
    coef, *_ = np.linalg.lstsq(np.column_stack([x, np.ones(len(x))]), y, rcond=None)
    pred = np.column_stack([flat, np.ones(len(flat))]) @ coef
    out["LinearRegression"] = _counts(_nearest(pred, ag_coords).reshape(M, H), S, g).mean(axis=0)
    out["Optimal"] = _counts(inputs["optimal"][c], S, g).mean(axis=0)
    out["Random"] = _counts(inputs["random"][c], S, g).mean(axis=0)
    return out


def reference_metrics(s, theta, goal):
    """Every grid metric of R_hat(s) = theta_s (onehot features) by the references, float64."""
    _, ag_next, stay, _, ag_coords = _grid(s)
    S, g = ag_next.shape[0], s.reirl.gamma
    g_idx = int(mdp_ref.grid_index(s.domain.agent_shape, goal[:2]))
    scale = max(np.max(np.abs(theta)), 1e-30)
    ties = theta >= theta.max() - TIE_RTOL * scale
    loss = mdp_ref.policy_loss(ag_next, g_idx, np.flatnonzero(ties), g, VI_SWEEPS, {})
    classic = mdp_ref.policy_loss_classic(ag_next, g_idx, theta, stay, g, VI_SWEEPS)
    V = mdp_ref.value_iteration(ag_next, theta, g, VI_SWEEPS)
    pi = mdp_ref.greedy_policy(ag_next, V, stay)
    state = np.arange(S)
    for _ in range(s.domain.horizon):
        state = ag_next[state, pi[state]]
    term = ag_coords[ties].mean(axis=0)
    return {"policy_loss_1e-2": 100.0 * loss, "policy_loss_classic": classic, "terminal_x": term[0],
            "terminal_y": term[1], "terminal_share": float(ties[state].mean()), "constant_reward": bool(ties.all())}


@pytest.fixture(scope="module")
def reference(engine):
    """The references' LSCDE fit, f_hats and converged REIRL solutions for every condition and method."""
    s, _, inputs = engine
    x, y, ci = inputs["x"], inputs["y"], inputs["centre_idx"]
    model = lscde_ref.fit_cv(x, y, np.arange(len(x)) % s.lscde.n_folds, ci, s.lscde.sigma_grid,
                             s.lscde.lambda_grid, s.lscde.n_folds, s.lscde.cv_mask_heldout_centres)
    F = _counts(inputs["samples"], _grid(s)[1].shape[0], s.reirl.gamma)
    out = {}
    for c in range(len(s.domain.goals)):
        for name, f_hat in reference_f_hats(s, inputs, c, model).items():
            theta, info = reirl_ref.reirl(f_hat, F, s.reirl.epsilon, s.reirl.step_size, REF_ITERS,
                                          s.reirl.max_backtracks, return_info=True)
            out[c, name] = dict(f_hat=f_hat, theta=theta, info=info)
    return model, F, out


def test_engine_reference__lscde_cv_choice(engine, reference):
    s, res, _ = engine
    model, _, _ = reference
    # The choice is an argmin over the 3 x 3 grid of CV scores; it is only a fair comparison where the best
    # score is clearly best (float64 scores agree to ~1e-12 across implementations).
    scores = np.sort(model["scores"].ravel())
    assert scores[1] - scores[0] > 1e-6 * abs(scores[0]), scores[:2]
    assert res.fit["sigma"][0, 0] == pytest.approx(model["sigma"], rel=1e-12)
    assert res.fit["lambda"][0, 0] == pytest.approx(model["lam"], rel=1e-12)


def test_engine_reference__reirl_solutions_and_metrics(engine, reference):
    """Per condition and method: theta where the dual is bounded, argmax R_hat and its metrics otherwise."""
    s, res, _ = engine
    _, F, ref = reference
    methods = s.experiment.methods
    n_bounded = n_argmax = 0
    for (c, name), r in ref.items():
        m = methods.index(name)
        theta_e = res.theta[c, m, 0, 0]
        theta_r, info = r["theta"], r["info"]
        where = f"condition {c}, {name}"
        bounded = info["prox_grad_norm"] < 1e-9 and np.linalg.norm(theta_r) < 1e3
        if bounded:
            # A finite maximiser of a concave dual whose smooth part is strictly concave on the span that
            # matters: both solvers converged to rounding level land on it. The dual is flat to second order
            # near its maximum, so theta agrees to ~sqrt(rounding) relative and the value to rounding.
            n_bounded += 1
            g_r = reirl_ref.dual(theta_r, r["f_hat"], F, s.reirl.epsilon)
            g_e = reirl_ref.dual(theta_e, r["f_hat"], F, s.reirl.epsilon)
            assert g_e == pytest.approx(g_r, rel=1e-9, abs=1e-9), where
            np.testing.assert_allclose(theta_e, theta_r, atol=1e-5 * max(1.0, np.abs(theta_r).max()),
                                       err_msg=where)
        # argmax R_hat: fixed by the converged problem where the reference's argmax has settled (the same over
        # its last half) and leads the runner-up by a clear margin (1e-3 of max |theta|, far above rounding).
        trace = info["argmax_trace"][REF_ITERS // 2:]
        top = np.sort(theta_r)[::-1]
        margin = (top[0] - top[1]) / max(np.abs(theta_r).max(), 1e-30)
        if np.all(trace == trace[-1]) and margin > 1e-3:
            n_argmax += 1
            assert int(np.argmax(theta_e)) == int(np.argmax(theta_r)), where
            want = reference_metrics(s, theta_r, s.domain.goals[c])
            for key in ("policy_loss_1e-2", "terminal_x", "terminal_y", "constant_reward"):
                assert res.metrics[key][c, m, 0, 0] == pytest.approx(want[key], abs=1e-9), (where, key)
        elif bounded:
            n_argmax += 1
            want = reference_metrics(s, theta_r, s.domain.goals[c])
            for key in ("policy_loss_1e-2", "terminal_x", "terminal_y", "constant_reward"):
                assert res.metrics[key][c, m, 0, 0] == pytest.approx(want[key], abs=1e-6), (where, key)
    # The checks above must have covered both kinds (seed 0 of this grid: the two density instances are bounded,
    # and all 10 have a settled argmax with a margin of at least 0.05).
    assert n_bounded >= 1 and n_argmax >= 8, (n_bounded, n_argmax)


def test_engine_reference__metrics_recomputed_from_the_engines_theta(engine):
    """Every per-repetition metric of every method, recomputed from theta by the references alone."""
    s, res, _ = engine
    for c, goal in enumerate(s.domain.goals):
        for m, name in enumerate(s.experiment.methods):
            want = reference_metrics(s, res.theta[c, m, 0, 0], goal)
            for key, value in want.items():
                # The classic loss divides by the domain's V*, which it builds in float32 whatever x64 says.
                tol = 1e-5 if key == "policy_loss_classic" else 1e-9
                assert res.metrics[key][c, m, 0, 0] == pytest.approx(value, abs=tol), (c, name, key)


def test_engine_reference__demonstrations_follow_their_policies(engine):
    """Expert and Optimal steps are optimal moves for the condition's own goal; Random's are not all optimal."""
    s, _, inputs = engine
    exp_next, ag_next, _, exp_coords, ag_coords = _grid(s)
    g = s.reirl.gamma
    for c, goal in enumerate(s.domain.goals):
        g_exp = int(mdp_ref.grid_index(s.domain.expert_shape, goal))
        g_ag = int(mdp_ref.grid_index(s.domain.agent_shape, goal[:2]))
        tied_exp = mdp_ref.tied_actions(exp_next, mdp_ref.value_iteration(
            exp_next, mdp_ref.onehot_reward(exp_next.shape[0], g_exp), g, VI_SWEEPS))
        tied_ag = mdp_ref.tied_actions(ag_next, mdp_ref.value_iteration(
            ag_next, mdp_ref.onehot_reward(ag_next.shape[0], g_ag), g, VI_SWEEPS))
        states = _nearest(inputs["expert"][c].reshape(-1, 3), exp_coords.astype(np.float64)).reshape(
            inputs["expert"][c].shape[:2])
        for name, traj, nxt, tied in (("expert", states, exp_next, tied_exp),
                                      ("optimal", inputs["optimal"][c], ag_next, tied_ag),
                                      ("random", inputs["random"][c], ag_next, tied_ag)):
            a, b = traj[:, :-1].ravel(), traj[:, 1:].ravel()
            moves = nxt[a] == b[:, None]  # [steps, A]: the actions that lead from a to b
            assert moves.any(axis=1).all(), (c, name)  # every step is a move of the grid
            optimal_step = (moves & tied[a]).any(axis=1)
            if name == "random":
                # 5 demos x 9 steps of a uniform policy over 9 moves: almost surely some are not optimal.
                assert not optimal_step.all(), c
            else:
                assert optimal_step.all(), (c, name)
        # The horizon (10) exceeds the largest distance to a goal (4): every expert demonstration ends there.
        np.testing.assert_array_equal(inputs["expert"][c][:, -1], np.broadcast_to(goal, (len(states), 3)))
        np.testing.assert_array_equal(inputs["optimal"][c][:, -1], g_ag)


def test_engine_reference__paired_samples_follow_the_domains_definition():
    """y^c uniform over the agent states, x^c = (y^c, z) with z uniform on 1..n (sec. IV-A): 5000 draws of the
    Domain's own sampler, the one the engine calls."""
    s = config.load(tiny_grid_dict())
    dom = grid3d2d.build(s)
    x, y = (np.asarray(a) for a in jax.jit(dom.paired_samples, static_argnums=2)(dom.params, jax.random.key(3), 5000))
    np.testing.assert_array_equal(x[:, :2], y)
    n = s.domain.expert_shape[2]
    z = x[:, 2].astype(int)
    assert set(np.unique(z)) == set(range(1, n + 1))
    counts = np.bincount(z, minlength=n + 1)[1:]
    assert np.all(np.abs(counts - 5000 / n) < 5 * np.sqrt(5000 / n)), counts  # 5 sd of a binomial count
    cells = np.bincount(mdp_ref.grid_index(s.domain.agent_shape, y.astype(int)), minlength=25)
    assert np.all(np.abs(cells - 200) < 5 * np.sqrt(200)), cells
