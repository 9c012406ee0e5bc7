"""The one tabular MDP type (jaxal/core/tabular.py), its solve stage (Algorithm 1, line 6) and the tabular_domain
builder (jaxal/domains/tabular.py), against float64 NumPy references (reference/)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal.core import mdp, tabular
from jaxal.domains import tabular as domain_tabular
from reference import lake_ref, mdp_ref

GAMMA = 0.9


def _random_stochastic(seed: int, S: int = 7, A: int = 3, B: int = 3):
    rng = np.random.default_rng(seed)
    nxt = rng.integers(0, S, (S, A, B)).astype(np.int32)
    prob = rng.dirichlet(np.ones(B), (S, A)).astype(np.float32)
    return nxt, prob


def _dense(nxt, prob):
    return mdp.dense_transitions(nxt, prob)


@pytest.mark.parametrize("stay", [4, -1])
def test_solve__deterministic_matches_the_numpy_reference(stay):
    ns, _, _ = mdp.grid_next_state((4, 5))
    reward = np.random.default_rng(0).normal(size=20).astype(np.float32)
    m = tabular.deterministic(ns, stay_action=stay)
    assert m.deterministic and m.next_state.shape == (20, 9, 1)
    sol = tabular.solve(m, jnp.asarray(reward), jnp.float32(GAMMA), 400, 1e-7)
    V = mdp_ref.value_iteration(ns, reward, GAMMA, 400, tol=1e-7)
    np.testing.assert_allclose(sol.values, V, rtol=1e-5, atol=1e-5)
    ref = mdp_ref.greedy_policy(ns, np.asarray(sol.values, np.float64), max(stay, 0))
    if stay < 0:  # no stay action: the lowest tied index
        ref = np.argmax(mdp_ref.tied_actions(ns, np.asarray(sol.values, np.float64)), axis=1)
    np.testing.assert_array_equal(sol.policy, ref)


def test_solve__stochastic_matches_the_numpy_reference():
    nxt, prob = _random_stochastic(1)
    reward = np.random.default_rng(2).normal(size=7).astype(np.float32)
    m = tabular.TabularMDP(jnp.asarray(nxt), jnp.asarray(prob), jnp.zeros((7, 0)), jnp.full(7, 1 / 7),
                           jnp.asarray(-1, jnp.int32))
    assert not m.deterministic
    sol = tabular.solve(m, jnp.asarray(reward), jnp.float32(GAMMA), 500, 1e-8)
    V, _, _ = lake_ref.value_iteration(_dense(nxt, prob).transpose(1, 0, 2), reward, GAMMA, 500, 1e-8)  # [A, S, S]
    np.testing.assert_allclose(sol.values, V, rtol=1e-5, atol=1e-5)
    Q = reward[:, None] + GAMMA * _dense(nxt, prob) @ np.asarray(sol.values, np.float64)
    best = Q.max(axis=1, keepdims=True)
    np.testing.assert_array_equal(sol.policy, np.argmax(Q >= best - 1e-5 * np.abs(best), axis=1))


def test_one_branch_runs_the_deterministic_kernels_and_agrees_with_the_stochastic_ones_to_the_bit():
    # B = 1 runs mdp.solve_values on next_state[..., 0]; the same table padded with a branch of probability 0
    # (B = 2) runs the stochastic kernels: the same values, policy, residual, sweeps and walks.
    ns, _, stay = mdp.grid_next_state((5, 4))
    det = tabular.deterministic(ns, stay_action=stay)
    pad = det._replace(next_state=jnp.concatenate([det.next_state] * 2, axis=-1),
                       prob=jnp.concatenate([det.prob, jnp.zeros_like(det.prob)], axis=-1))
    reward = jax.random.normal(jax.random.key(0), (20,))
    a = tabular.solve(det, reward, jnp.float32(0.95), 300)
    b = tabular.solve(pad, reward, jnp.float32(0.95), 300)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    mask = jnp.asarray(np.random.default_rng(7).random((20, 9)) < 0.3).at[:, stay].set(True)  # a few allowed
    key = jax.random.key(1)
    np.testing.assert_array_equal(tabular.start_walks(key, det, mask, 30, 9),
                                  tabular.start_walks(key, pad, mask, 30, 9))
    walks = tabular.start_walks(key, det, mask, 30, 9, uniform=True)
    np.testing.assert_array_equal(walks, tabular.start_walks(key, pad, mask, 30, 9, uniform=True))
    ns_walked = np.asarray(ns)[np.asarray(walks[:, :-1])]  # [30, 8, A]: each step took an allowed action
    took = ns_walked == np.asarray(walks[:, 1:])[..., None]
    assert np.all(np.any(took & np.asarray(mask)[np.asarray(walks[:, :-1])], axis=-1))


def test_greedy__a_traced_stay_action_gives_the_static_policy():
    q = jnp.asarray(np.random.default_rng(3).integers(0, 3, (40, 5)), jnp.float32)  # many ties
    for stay in (-1, 0, 2, 4):
        traced = jax.jit(tabular.greedy)(q, jnp.asarray(stay, jnp.int32))
        np.testing.assert_array_equal(traced, mdp.greedy_policy(q, stay))


def test_visit_features_and_final_states():
    ns, _, stay = mdp.grid_next_state((6,))
    m = tabular.deterministic(ns, stay_action=stay)
    traj = tabular.start_walks(jax.random.key(4), m, tabular.all_actions(m), 5, 8, uniform=True)
    gamma = jnp.float32(0.8)
    dense = np.zeros((5, 6))
    for i, row in enumerate(np.asarray(traj)):
        for t, s in enumerate(row):
            dense[i, s] += 0.8 ** t
    np.testing.assert_allclose(tabular.visit_features(traj, 6, gamma, None), dense, rtol=1e-6)
    psi = jax.random.normal(jax.random.key(5), (6, 3))
    np.testing.assert_allclose(tabular.visit_features(traj, 6, gamma, psi), dense @ np.asarray(psi), rtol=1e-5,
                               atol=1e-6)
    implicit = tabular.visit_features(traj, 6, gamma, None, implicit=True)
    np.testing.assert_array_equal(implicit.states, traj)
    np.testing.assert_allclose(implicit.discount, 0.8 ** np.arange(8), rtol=1e-6)
    policy = jnp.full((6,), 2, jnp.int32)  # always +1: everything ends at the right end
    np.testing.assert_array_equal(tabular.final_states(m, policy, 6), np.full(6, 5))


def test_absorbing_at_makes_rows_self_loops():
    nxt, prob = _random_stochastic(6)
    m = tabular.TabularMDP(jnp.asarray(nxt), jnp.asarray(prob), jnp.zeros((7, 0)), jnp.full(7, 1 / 7),
                           jnp.asarray(-1, jnp.int32))
    ends = jnp.asarray([False, True, False, False, True, False, False])
    out = tabular.absorbing_at(m, ends)
    P = _dense(out.next_state, out.prob)
    np.testing.assert_array_equal(P[1], np.eye(7)[[1, 1, 1]])
    np.testing.assert_array_equal(P[4], np.eye(7)[[4, 4, 4]])
    np.testing.assert_allclose(P[0], _dense(nxt, prob)[0])


def _grid_settings():
    from jaxal import config
    from tests.conftest import tiny_grid_dict

    return config.load(tiny_grid_dict(**{"vi.n_sweeps": 50}))


def test_tabular_domain__writes_the_skeleton_and_refuses_a_reserved_metric():
    from jaxal.domains import grid3d2d

    s = _grid_settings()
    dom = grid3d2d.build(s)
    p = dom.params
    theta = jax.nn.one_hot(int(p.agent_goal[0]), p.agent.n_states)
    out = dom.evaluate(p, jnp.int32(0), theta, theta, jnp.float32(s.reirl.gamma))
    assert set(domain_tabular.RESERVED) <= set(out)
    assert float(out["policy_loss_1e-2"]) == 0.0 and bool(out["argmax_stable"]) and not bool(out["constant_reward"])
    ref = mdp_ref.greedy_policy(np.asarray(p.agent.table), mdp_ref.value_iteration(
        np.asarray(p.agent.table), np.asarray(theta), s.reirl.gamma, 50, tol=s.vi.tol), int(p.agent.stay_action))
    np.testing.assert_array_equal(out["greedy_policy"], ref)
    model, horizon = dom.tabular_model(p)
    assert model.psi is None and horizon == s.domain.horizon and model.mdp is p.agent

    def bad_metrics(p, c, ev):
        return {"vi_sweeps": ev.reward}

    bad = domain_tabular.tabular_domain(s, name="bad", params=p, condition_labels=("a",), feature_map=dom.feature_map,
                                        paired_samples=dom.paired_samples, metrics_of=bad_metrics)
    with pytest.raises(ValueError, match=r"bad: metrics_of returns \['vi_sweeps'\], names tabular_domain reserves"):
        bad.evaluate(p, jnp.int32(0), theta, theta, jnp.float32(0.9))


def test_settings_fields_the_builder_reads_exist():
    # tabular_domain reads these settings; a rename elsewhere must fail here, not at a user's first run.
    s = _grid_settings()
    for section, name in (("domain", "n_demos"), ("domain", "horizon"), ("reirl", "n_samples"), ("features", "kind"),
                          ("vi", "n_sweeps"), ("vi", "tol")):
        assert name in {f.name for f in dataclasses.fields(getattr(s, section))}, (section, name)
