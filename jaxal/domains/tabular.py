"""Tabular domains written once (docs/domains.md): ``tabular_domain`` builds a ``Domain`` from an expert and a
learner ``TabularMDP`` (``jaxal.core.tabular``), their optimal actions per condition and the learner's reward
features; the domain supplies its config, params, paired samples and its own metrics.

The builder writes what every tabular domain shares (docs/design.md 3.3-3.4): expert demonstrations that follow
the optimal expert policy of condition c (uniform tie-breaking), the baselines' optimal and random walks, REIRL's
uniform random walks, the discounted visit features, MCE IRL's model, and ``evaluate``'s skeleton: R_hat = psi
theta, forward RL on it (Algorithm 1, line 6: ``tabular.solve``), and the reserved outputs (``RESERVED``) beside
the domain's metrics.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxal.core import mce, metrics, tabular
from jaxal.core.features import FeatureMap
from jaxal.core.tabular import TabularMDP
from jaxal.domains.base import Domain

if TYPE_CHECKING:
    from jaxal.config import Settings

# What ``tabular_domain``'s ``evaluate`` adds to a domain's metrics (results.json's summary counts the first four,
# jaxal/runner.py; the last two are ``base.LEARNED_OUTPUTS``, saved to artifacts.npz and never tabulated).
RESERVED = ("constant_reward", "argmax_stable", "vi_residual", "vi_sweeps", "R_hat", "greedy_policy")


class Evaluation(NamedTuple):
    """What a tabular domain's metrics read for one condition and one learned reward."""

    reward: jax.Array  # [S] R_hat = psi theta over the learner's states
    ties: jax.Array  # [S] bool: the states tied for max R_hat (``metrics.argmax_ties``)
    policy: jax.Array  # int32[S] the greedy policy of forward RL on R_hat
    gamma: jax.Array  # [] discount


@functools.partial(jax.jit, static_argnames=("n_sweeps",))
def goal_masks(m: TabularMDP, goals: jax.Array, gamma: jax.Array, n_sweeps: int):
    """Optimal actions (within ``mdp.TIE_RTOL``: uniform tie-breaking) and values for reward 1 at each goal state of
    a ``TabularMDP`` (deterministic or stochastic).

    Args:
      m: the MDP; goals: [G] int32 goal states, -1 where a condition has none (then every action is allowed and
        V = 0); gamma: [] discount; n_sweeps: static value-iteration sweeps.
    Returns:
      (mask [G, S, A] bool, V [G, S]).
    """
    masks, values = tabular.optimal_masks(m, jax.nn.one_hot(goals, m.n_states), gamma, n_sweeps)
    return jnp.where(goals[:, None, None] >= 0, masks, True), values


def tabular_domain(
    s: Settings,
    *,
    name: str,
    params: Any,
    condition_labels: tuple[str, ...],
    feature_map: FeatureMap,
    paired_samples: Callable,
    metrics_of: Callable[[Any, jax.Array, Evaluation], dict],
    condition_has_truth: tuple[bool, ...] | None = None,
    uniform_starts: bool = True,
    planning_model: Callable[[Any, jax.Array], TabularMDP] | None = None,
    optimal_model: Callable[[Any, jax.Array], TabularMDP] | None = None,
    implicit: bool = False,
    learned: bool = True,
) -> Domain:
    """A tabular domain as a ``Domain``: the shared functions, with the domain's paired samples and metrics.

    ``params`` is the domain's pytree (a NamedTuple); the builder reads its fields ``expert`` and ``agent``
    (``TabularMDP``s: the state features are x(s) and y(s); ``initial`` is where walks start),
    ``expert_opt_mask`` [C, S_x, A_x] and ``agent_opt_mask`` [C, S_y, A_y] (the optimal actions per condition,
    e.g. ``goal_masks``) and ``psi_table`` [S_y, K] (the reward features of every learner state), or None with
    one-hot features (psi = I, so R_hat = theta without an [S_y, S_y] identity: the link arms' 3344 states).

    Args:
      s: the run's settings (``domain.n_demos``, ``domain.horizon``, ``reirl.n_samples``, ``features.kind``,
        ``vi.n_sweeps``, ``vi.tol``).
      name, condition_labels, feature_map: ``Domain``'s; condition_has_truth: default True for every condition.
      paired_samples(params, key, n_max) -> (x, y): the domain's paired samples.
      metrics_of(params, c, Evaluation) -> dict: the domain's own metrics for condition c (``RESERVED`` is added).
      uniform_starts: walks start uniformly over the states by ``jax.random.randint`` (the grids' draws); False:
        from each MDP's ``initial``.
      planning_model(params, reward) -> TabularMDP: the learner's model that forward RL on R_hat plans in (default
        ``params.agent``); optimal_model(params, c): the model of the Optimal baseline's walks (default the same).
      implicit: the one-hot features of REIRL's samples as implicit ``reirl.VisitCounts``.
      learned: return ``R_hat`` and ``greedy_policy`` (artifacts.npz).
    Returns:
      ``Domain`` with ``tabular_model`` (MCE IRL's model) set.
    """
    kind = s.features.kind
    d = s.domain
    n_demos, horizon, n_samples, n_sweeps, tol = d.n_demos, d.horizon, s.reirl.n_samples, s.vi.n_sweeps, s.vi.tol
    psi_of = (lambda p: None) if kind == "onehot" else (lambda p: p.psi_table)

    def expert_demos(p, key, c):
        walks = tabular.start_walks(key, p.expert, p.expert_opt_mask[c], n_demos, horizon, uniform_starts)
        return p.expert.state_features[walks]

    def agent_demos(p, key, c, kind_: str):
        if kind_ == "optimal":
            m = p.agent if optimal_model is None else optimal_model(p, c)
            return tabular.start_walks(key, m, p.agent_opt_mask[c], n_demos, horizon, uniform_starts)
        mask = jnp.ones_like(p.agent_opt_mask[c])
        return tabular.start_walks(key, p.agent, mask, n_demos, horizon, uniform_starts)

    def reirl_samples(p, key):
        return tabular.start_walks(key, p.agent, tabular.all_actions(p.agent), n_samples, horizon, uniform_starts)

    def trajectory_features(p, obs, gamma):
        return tabular.visit_features(obs, p.agent.n_states, gamma, psi_of(p), implicit)

    def reward_of(p, theta):
        return theta if p.psi_table is None else p.psi_table @ theta

    def evaluate(p, c, theta, theta_half, gamma):
        reward = reward_of(p, theta)
        ties = metrics.argmax_ties(reward)
        model = p.agent if planning_model is None else planning_model(p, reward)
        sol = tabular.solve(model, reward, gamma, n_sweeps, tol)
        out = dict(metrics_of(p, c, Evaluation(reward, ties, sol.policy, gamma)))
        clash = sorted(set(out) & set(RESERVED))
        if clash:
            raise ValueError(f"{name}: metrics_of returns {clash}, names tabular_domain reserves ({RESERVED})")
        out.update(metrics.reward_flags(ties, reward_of(p, theta_half)), vi_residual=sol.residual,
                   vi_sweeps=sol.sweeps)
        if learned:
            out.update(R_hat=reward, greedy_policy=sol.policy)
        return out

    def tabular_model(p):
        # MCE IRL (irl.solvers): the learner's own model, counted over the demonstrations' ``horizon`` states.
        return mce.TabularModel(p.agent, psi_of(p)), horizon

    return Domain(
        name=name,
        condition_labels=tuple(condition_labels),
        condition_has_truth=tuple(True for _ in condition_labels) if condition_has_truth is None
        else tuple(condition_has_truth),
        feature_kind=kind,
        feature_map=feature_map,
        params=params,
        paired_samples=paired_samples,
        expert_demos=expert_demos,
        agent_demos=agent_demos,
        reirl_samples=reirl_samples,
        trajectory_features=trajectory_features,
        evaluate=evaluate,
        tabular_model=tabular_model,
    )
