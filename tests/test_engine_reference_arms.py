"""The link arms through ``run_batch`` against the float64 references: Table IV recomputed from the engine's theta.

A small float64 run (2 repetitions, short REIRL) of the paper's arms. The references (``mdp_ref`` value
iteration and greedy policy, the rollout from the agent's start, the tip direction by trigonometry) take each
method's theta from the engine and the domain's transition tables (checked against an independent geometry in
tests/test_linkarms.py), and recompute every per-repetition metric of Table IV: the end points of the three
links, the direction of the tip against the expert's, whether the goal was reached, and the tie flags. The LSCDE
choice is recomputed from the engine's paired samples and centres, and the demonstrations are checked against
the references' optimal policies.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal import config
from jaxal.core import lscde
from jaxal.core.keys import repetition_keys, repetition_subkeys
from jaxal.domains import linkarms as L
from jaxal.engine.batch import run_batch
from reference import lscde_ref, mdp_ref

VI_SWEEPS = 400
N_REPS = 2
TIE_RTOL = 1e-6  # jaxal.core.metrics.ARGMAX_RTOL


@pytest.fixture(scope="module")
def arms():
    with jax.enable_x64(True):
        s = config.load({"domain": {"name": "linkarms"},
                         "reirl": {"n_samples": 100, "n_iters": 50},
                         "vi": {"n_sweeps": VI_SWEEPS},
                         "experiment": {"n_reps": N_REPS, "x64": True, "figures": False}})
        dom = L.build(s)
        res = run_batch(dom, s, config.hypers(s, np.float64))
        keys = repetition_keys(s.experiment.seed, N_REPS)
        k = repetition_subkeys(keys[0])
        n = s.domain.n_paired
        x, y = dom.paired_samples(dom.params, k.pairs, n)
        centre_idx, _ = lscde.choose_centres(k.centres, jnp.ones(n), min(s.lscde.n_kernels, n))
        expert = [np.asarray(dom.expert_demos(dom.params, k.demos, c)) for c in range(2)]
        k_opt, k_rand = jax.random.split(k.baselines)
        optimal = np.asarray(dom.agent_demos(dom.params, k_opt, 0, "optimal"))
        random = np.asarray(dom.agent_demos(dom.params, k_rand, 0, "random"))
    inputs = dict(x=np.asarray(x, np.float64), y=np.asarray(y, np.float64), centre_idx=np.asarray(centre_idx),
                  expert=expert, optimal=optimal, random=random)
    return s, dom, res, inputs


def reference_table4(s, dom, theta, c):
    """Table IV's metrics of R_hat(s) = theta_s (onehot features) for condition c, by the references."""
    a = dom.params
    nxt = np.asarray(a.agent.table)
    feats = np.asarray(a.agent.state_features, np.float64)
    scale = max(np.max(np.abs(theta)), 1e-30)
    ties = theta >= theta.max() - TIE_RTOL * scale
    V = mdp_ref.value_iteration(nxt, theta, s.reirl.gamma, VI_SWEEPS)
    pi = mdp_ref.greedy_policy(nxt, V, L.AGENT_STAY)
    state = int(a.agent_init)
    for _ in range(s.domain.eval_steps):
        state = int(nxt[state, pi[state]])
    ends = feats[state]
    goal = np.deg2rad(np.asarray(s.domain.expert_goals[c], np.float64))
    tip = np.array([np.cos(goal).sum(), np.sin(goal).sum()])
    error = abs((np.arctan2(ends[5], ends[4]) - np.arctan2(tip[1], tip[0]) + np.pi) % (2 * np.pi) - np.pi)
    out = {name: ends[i] for i, name in enumerate(L.END_METRICS)}
    out.update(direction_error_deg=np.rad2deg(error),
               direction_match=float(error <= np.deg2rad(360.0 / 16) / 2 + L.DIRECTION_TOL),
               terminal_fixed=bool(nxt[state, pi[state]] == state), terminal_at_argmax=bool(ties[state]),
               constant_reward=bool(ties.all()))
    if s.domain.agent_goals[c] is not None:
        out["goal_reached"] = float(state == int(a.agent_goal[c]))
    return out


def test_arms_reference__table4_recomputed_from_the_engines_theta(arms):
    s, dom, res, _ = arms
    for c in range(2):
        for m, name in enumerate(s.experiment.methods):
            for r in range(N_REPS):
                want = reference_table4(s, dom, res.theta[c, m, 0, r], c)
                for key, value in want.items():
                    got = res.metrics[key][c, m, 0, r]
                    # The domain keeps the arms' features and the expert's direction in float32 whatever x64
                    # says: float32 resolution (1e-7 relative, ~1e-5 deg) bounds the continuous metrics.
                    tol = 1e-4 if key == "direction_error_deg" else 1e-6
                    assert got == pytest.approx(value, abs=tol), (c, name, r, key)
    assert np.all(np.isnan(res.metrics["goal_reached"][1]))  # condition b has no agent ground truth


def test_arms_reference__lscde_cv_choice(arms):
    s, _, res, inputs = arms
    x, y = inputs["x"], inputs["y"]
    model = lscde_ref.fit_cv(x, y, np.arange(len(x)) % s.lscde.n_folds, inputs["centre_idx"], s.lscde.sigma_grid,
                             s.lscde.lambda_grid, s.lscde.n_folds, s.lscde.cv_mask_heldout_centres)
    scores = np.sort(model["scores"].ravel())
    assert scores[1] - scores[0] > 1e-6 * abs(scores[0]), scores[:2]  # a clear choice
    assert res.fit["sigma"][0, 0] == pytest.approx(model["sigma"], rel=1e-12)
    assert res.fit["lambda"][0, 0] == pytest.approx(model["lam"], rel=1e-12)


def test_arms_reference__demonstrations_follow_their_policies(arms):
    """Expert steps are optimal for each condition's goal and end there; Optimal's are optimal agent moves;
    Random's are moves of the agent's table, not all optimal."""
    s, dom, _, inputs = arms
    a = dom.params
    g = s.reirl.gamma
    ex_next, ag_next = np.asarray(a.expert.table), np.asarray(a.agent.table)
    ex_feats = np.asarray(a.expert.state_features, np.float64)

    def tied(nxt, goal):
        return mdp_ref.tied_actions(nxt, mdp_ref.value_iteration(nxt, mdp_ref.onehot_reward(nxt.shape[0], goal), g,
                                                                 VI_SWEEPS))

    for c in range(2):
        states = np.argmin(lscde_ref.sqdist(inputs["expert"][c].reshape(-1, 4), ex_feats), axis=1).reshape(
            inputs["expert"][c].shape[:2])
        t = tied(ex_next, int(a.expert_goal[c]))
        step_ok = (ex_next[states[:, :-1]] == states[:, 1:, None]) & t[states[:, :-1]]
        assert step_ok.any(axis=-1).all(), c
        assert np.all(states[:, -1] == int(a.expert_goal[c])), c  # 50 steps reach the goal and stay
    t = tied(ag_next, int(a.agent_goal[0]))
    for name, traj in (("optimal", inputs["optimal"]), ("random", inputs["random"])):
        moves = ag_next[traj[:, :-1]] == traj[:, 1:, None]
        assert moves.any(axis=-1).all(), name
        optimal_step = (moves & t[traj[:, :-1]]).any(axis=-1)
        assert optimal_step.all() if name == "optimal" else not optimal_step.all(), name


def test_arms_reference__proposed_points_and_reaches_where_random_does_not(arms):
    """The paper's outcome (Table IV) at this size: in condition b the Proposed arm points where the expert does
    more often than the Random baseline's, and in condition a it reaches the goal more often."""
    s, _, res, _ = arms
    P, R = s.experiment.methods.index("Proposed"), s.experiment.methods.index("Random")
    match, reached = res.metrics["direction_match"][1, :, 0], res.metrics["goal_reached"][0, :, 0]
    assert match[P].mean() > match[R].mean(), match
    assert reached[P].mean() > reached[R].mean(), reached
