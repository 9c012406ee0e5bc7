"""MCE IRL (jaxal.core.mce) against a float64 NumPy transcription of the same algorithm, and its fixed points."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import logsumexp

from jaxal.core import mce, mdp
from jaxal.core import tabular as core_tabular
from jaxal.core.tabular import TabularMDP
from jaxal.domains import tabular


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


def random_model(seed: int, n_states=6, n_actions=3, n_succ=2, n_features=3, onehot=False):
    """A small stochastic MDP as successor lists, random features and start distribution (float64 NumPy)."""
    rng = np.random.default_rng(seed)
    nxt = rng.integers(0, n_states, (n_states, n_actions, n_succ)).astype(np.int32)
    prob = rng.uniform(0.1, 1.0, (n_states, n_actions, n_succ))
    prob /= prob.sum(-1, keepdims=True)
    psi = None if onehot else rng.normal(size=(n_states, n_features))
    d0 = rng.uniform(0.1, 1.0, n_states)
    return nxt, prob, psi, d0 / d0.sum()


def as_model(nxt, prob, psi, d0) -> mce.TabularModel:
    m = TabularMDP(jnp.asarray(nxt), jnp.asarray(prob), jnp.zeros((len(d0), 0)), jnp.asarray(d0),
                   jnp.asarray(-1, jnp.int32))
    return mce.TabularModel(m, None if psi is None else jnp.asarray(psi))


# --- the NumPy reference (float64, dense transitions) ------------------------------------------------------


def dense_transitions(nxt, prob):
    S, A, B = nxt.shape
    P = np.zeros((S, A, S))
    for s in range(S):
        for a in range(A):
            for b in range(B):
                P[s, a, nxt[s, a, b]] += prob[s, a, b]
    return P


def ref_expected_features(nxt, prob, psi, d0, theta, gamma, H):
    P = dense_transitions(nxt, prob)
    feats = np.eye(len(d0)) if psi is None else psi
    R = feats @ theta
    V = R.copy()
    pis = []
    for _ in range(H - 1):  # t = H-2, ..., 0
        Q = R[:, None] + gamma * P @ V
        V = logsumexp(Q, axis=1)
        pis.append(np.exp(Q - V[:, None]))
    pis = pis[::-1]
    D, total = d0.copy(), d0.copy()
    for t, pi in enumerate(pis):
        D = np.einsum("s,sa,sax->x", D, pi, P)
        total += gamma ** (t + 1) * D
    return total @ feats, V


def ref_mce_irl(nxt, prob, psi, d0, f_hat, gamma, H, eps, lr, n_iters, tol, fista=False, direction_tol=0.0,
                window=mce.WINDOW):
    """Proximal gradient ascent (optax.sgd + soft thresholding) or FISTA without restart, with the gradient and
    direction stopping rules: the kernel's loop written out."""
    theta = np.zeros_like(f_hat)
    theta_prev, m, u_window = theta.copy(), 1.0, theta.copy()
    soft = lambda z, t: np.sign(z) * np.maximum(np.abs(z) - t, 0.0)  # noqa: E731
    for it in range(n_iters):
        if fista:
            m_next = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * m * m))
            y, m = theta + (m - 1.0) / m_next * (theta - theta_prev), m_next
        else:
            y = theta
        g = f_hat - ref_expected_features(nxt, prob, psi, d0, y, gamma, H)[0]
        G = np.linalg.norm(soft(y + lr * g, lr * eps) - y) / lr
        if G <= tol * np.linalg.norm(f_hat):
            return theta, it, mce.STOP_GRADIENT
        theta_prev, theta = theta, soft(y + lr * g, lr * eps)
        u = theta / np.linalg.norm(theta)
        if (it + 1) % window == 0:
            if direction_tol > 0 and it + 1 >= 2 * window and np.linalg.norm(u - u_window) <= direction_tol:
                return theta, it + 1, mce.STOP_DIRECTION
            u_window = u
    return theta, n_iters, mce.STOP_CAP


# --- tests --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("onehot", [False, True])
@pytest.mark.parametrize("H", [1, 2, 7])
def test_expected_features__match_reference(x64, onehot, H):
    nxt, prob, psi, d0 = random_model(0, onehot=onehot)
    theta = np.random.default_rng(1).normal(size=len(d0) if onehot else 3)
    want, V0 = ref_expected_features(nxt, prob, psi, d0, theta, 0.9, H)
    model = as_model(nxt, prob, psi, d0)
    got = mce.expected_features(model, jnp.asarray(theta), jnp.asarray(0.9), H)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-6, atol=1e-9)
    V, _ = mce.soft_value_iteration(model, mce.state_reward(model, jnp.asarray(theta)), jnp.asarray(0.9), H)
    np.testing.assert_allclose(np.asarray(V), V0, rtol=1e-6, atol=1e-9)


def test_gradient__is_the_autodiff_gradient_of_the_dual(x64):
    nxt, prob, psi, d0 = random_model(2)
    model = as_model(nxt, prob, psi, d0)
    f_hat = jnp.asarray([0.3, -1.0, 2.0])
    theta = jnp.asarray([0.5, -0.2, 0.1])
    auto = jax.grad(lambda th: mce.smooth_dual(f_hat, model, th, jnp.asarray(0.95), 6))(theta)
    np.testing.assert_allclose(np.asarray(mce.gradient(f_hat, model, theta, jnp.asarray(0.95), 6)), np.asarray(auto),
                               rtol=1e-6, atol=1e-10)


@pytest.mark.parametrize("optimizer", ["sgd", "fista"])
@pytest.mark.parametrize("eps", [0.0, 0.05])
def test_mce_irl__matches_reference_loop(x64, eps, optimizer):
    nxt, prob, psi, d0 = random_model(3)
    f_hat = ref_expected_features(nxt, prob, psi, d0, np.array([1.0, -0.5, 0.3]), 0.9, 5)[0]
    want, it, reason = ref_mce_irl(nxt, prob, psi, d0, f_hat, 0.9, 5, eps, 0.1, 300, 1e-4, optimizer == "fista")
    penalty = "l1" if eps else "none"
    res = mce.mce_irl(jnp.asarray(f_hat), as_model(nxt, prob, psi, d0), jnp.asarray(0.9),
                      mce.MCEHyper(jnp.asarray(eps), jnp.asarray(0.1)),
                      mce.MCEStatic(5, 300, 1e-4, optimizer, penalty, 0.0))
    np.testing.assert_allclose(np.asarray(res.theta), want, rtol=1e-6, atol=1e-9)
    assert (int(res.n_iters), int(res.stop_reason)) == (it, reason)


@pytest.mark.parametrize("optimizer", ["sgd", "fista"])
def test_mce_irl__an_unbounded_dual_stops_on_its_direction(x64, optimizer):
    # f_hat with twice the visits any policy makes (sum_t gamma^t D_t sums to sum_t gamma^t): no theta matches it
    # within eps, the dual grows without bound along a ray, G stays away from 0; the direction rule ends the run.
    nxt, prob, psi, d0 = random_model(7, onehot=True)
    reach = ref_expected_features(nxt, prob, psi, d0, np.linspace(-1.0, 1.0, len(d0)), 0.9, 6)[0]
    f_hat = 2.0 * reach
    fista = optimizer == "fista"
    want, it, reason = ref_mce_irl(nxt, prob, psi, d0, f_hat, 0.9, 6, 0.05, 0.3, 3000, 1e-3, fista, 1e-3)
    assert reason == mce.STOP_DIRECTION and it < 3000
    model, hyper = as_model(nxt, prob, psi, d0), mce.MCEHyper(jnp.asarray(0.05), jnp.asarray(0.3))
    res = mce.mce_irl(jnp.asarray(f_hat), model, jnp.asarray(0.9), hyper,
                      mce.MCEStatic(6, 3000, 1e-3, optimizer, "l1", 1e-3))
    assert (int(res.n_iters), int(res.stop_reason)) == (it, reason)
    np.testing.assert_allclose(np.asarray(res.theta), want, rtol=1e-6, atol=1e-9)
    off = mce.mce_irl(jnp.asarray(f_hat), model, jnp.asarray(0.9), hyper,
                      mce.MCEStatic(6, 3000, 1e-3, optimizer, "l1", 0.0))  # the rule off: to the cap
    assert (int(off.n_iters), int(off.stop_reason)) == (3000, mce.STOP_CAP)
    assert float(off.grad_norm) > 1e-3 * np.linalg.norm(f_hat)


def test_gradient__vanishes_at_the_experts_reward_and_the_solver_finds_it(x64):
    # Two features on a six-state stochastic MDP: the dual is strictly concave (checked), so theta* is identifiable.
    nxt, prob, psi, d0 = random_model(4, n_features=2)
    model = as_model(nxt, prob, psi, d0)
    gamma, H = jnp.asarray(0.9), 8
    theta_star = jnp.asarray([0.8, -0.4])
    f_hat = mce.expected_features(model, theta_star, gamma, H)
    assert float(jnp.linalg.norm(mce.gradient(f_hat, model, theta_star, gamma, H))) < 1e-12
    hess = jax.hessian(lambda th: mce.smooth_dual(f_hat, model, th, gamma, H))(theta_star)
    assert float(jnp.max(jnp.linalg.eigvalsh(hess))) < -1e-3
    for opt in mce.OPTIMIZERS:
        res = mce.mce_irl(f_hat, model, gamma, mce.MCEHyper(jnp.asarray(0.0), jnp.asarray(0.1)),
                          mce.MCEStatic(H, 5000, 1e-8, opt, "none", 0.0))
        assert int(res.stop_reason) == mce.STOP_GRADIENT, opt
        np.testing.assert_allclose(np.asarray(res.theta), np.asarray(theta_star), atol=1e-5)


def test_deterministic_table_is_the_one_successor_case(x64):
    nxt, _, psi, d0 = random_model(5, n_succ=1)
    one = as_model(nxt, np.ones(nxt.shape), psi, d0)
    split = as_model(np.repeat(nxt, 2, axis=2), np.full(nxt.shape[:2] + (2,), 0.5), psi, d0)
    theta = jnp.asarray([0.2, 1.0, -0.7])
    a = mce.expected_features(one, theta, jnp.asarray(0.9), 6)
    b = mce.expected_features(split, theta, jnp.asarray(0.9), 6)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12)


def test_greedy_policy_under_the_recovered_reward_reaches_the_goal():
    # The engine's setting on a small grid: one-hot features, f_hat the optimal demonstrations' own visitation.
    side, H, gamma = 5, 12, jnp.float32(0.98)
    ns, _, stay = mdp.grid_next_state((side, side))
    S = ns.shape[0]
    model = mce.TabularModel(core_tabular.deterministic(ns), None)
    for goal in (0, 12, 18):
        mask, _ = tabular.goal_masks(model.mdp, jnp.asarray([goal]), gamma, 200)
        log_pi = jnp.log(mask[0] / jnp.sum(mask[0], axis=1, keepdims=True))
        f_hat = mce.visitation(model, jnp.broadcast_to(log_pi, (H - 1,) + log_pi.shape), gamma)
        res = mce.mce_irl(f_hat, model, gamma, mce.MCEHyper(jnp.float32(0.05), jnp.float32(mce.LEARNING_RATE)),
                          mce.MCEStatic(H))
        policy = core_tabular.solve(model.mdp._replace(stay_action=jnp.int32(stay)), res.theta, gamma, 200).policy
        final = mdp.rollout(mdp.policy_successor(jnp.asarray(ns), policy), jnp.arange(S), 2 * side)
        assert np.all(np.asarray(final) == goal), (goal, np.asarray(final))


def test_bad_settings_are_value_errors():
    nxt, prob, psi, d0 = random_model(6)
    model = as_model(nxt, prob, psi, d0)
    hyper = mce.MCEHyper(jnp.float32(0.0), jnp.float32(0.1))
    with pytest.raises(ValueError, match="mce_optimizer"):
        mce.mce_irl(jnp.zeros(3), model, jnp.float32(0.9), hyper, mce.MCEStatic(3, optimizer="lbfgs"))
    with pytest.raises(ValueError, match="mce_penalty"):
        mce.mce_irl(jnp.zeros(3), model, jnp.float32(0.9), hyper, mce.MCEStatic(3, penalty="l3"))
    with pytest.raises(ValueError, match="mce_direction_tol"):
        mce.mce_irl(jnp.zeros(3), model, jnp.float32(0.9), hyper, mce.MCEStatic(3, direction_tol=-1.0))


# --- the engine: MCE rows beside REIRL's on the same f_hat ------------------------------------------------------


@pytest.fixture(scope="module")
def both_solvers():
    from jaxal import config
    from jaxal.domains import grid3d2d
    from jaxal.engine.batch import run_batch
    from tests.conftest import tiny_grid_dict

    methods = ["Proposed", "Optimal", "Random"]
    out = {}
    for solvers in (["reirl"], ["reirl", "mce"]):
        s = config.load(tiny_grid_dict(**{"experiment.methods": methods, "irl.solvers": solvers}))
        dom = grid3d2d.build(s)
        out[tuple(solvers)] = (s, dom, run_batch(dom, s, config.hypers(s)))
    return out


def test_engine__mce_rows_follow_reirls_and_leave_them_unchanged(both_solvers):
    from jaxal.engine.plan import row_labels, row_methods

    s1, _, one = both_solvers[("reirl",)]
    s2, _, two = both_solvers[("reirl", "mce")]
    assert row_labels(s1) == ("Proposed", "Optimal", "Random")
    assert row_labels(s2) == ("Proposed", "Optimal", "Random",
                              "Proposed [MCE]", "Optimal [MCE]", "Random [MCE]")
    assert row_methods(s2) == ("Proposed", "Optimal", "Random") * 2
    assert two.batch_shape == (2, 6, 1, 2) and two.theta.shape[1] == 6
    np.testing.assert_array_equal(two.theta[:, :3], one.theta)
    for name, value in one.metrics.items():
        np.testing.assert_array_equal(two.metrics[name][:, :3], value, err_msg=name)
    # The same data: LSCDE's fallbacks are f_hat's and repeat for the MCE rows.
    np.testing.assert_array_equal(two.metrics["lscde_fallbacks"][:, 3:], one.metrics["lscde_fallbacks"])


def test_engine__mce_on_the_optimal_demonstrations_finds_the_goal(both_solvers):
    s, dom, res = both_solvers[("reirl", "mce")]
    loss = res.metrics["policy_loss_1e-2"]  # [C, M, 1, R]
    np.testing.assert_array_equal(loss[:, 4], 0.0)  # Optimal [MCE]
    assert np.all(loss[:, 5] > 0)  # Random [MCE]: a uniform walk's visits point nowhere in particular
    assert np.all(res.metrics["reirl_stop_reason"][:, 3:] <= mce.STOP_DIRECTION)


def test_engine__a_domain_without_a_tabular_model_refuses_mce(both_solvers):
    from jaxal import config
    from jaxal.engine.repetition import make_repetition

    s, dom, _ = both_solvers[("reirl", "mce")]
    with pytest.raises(config.ConfigError, match=r"irl\.solvers.*no tabular model"):
        make_repetition(dom._replace(tabular_model=None), s)
