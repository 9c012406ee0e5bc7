"""A corridor seen through two coordinate systems: a small tabular domain as a jaxal plug-in (docs/domains.md).

Agent: positions y in {1..L} along a corridor, 3 actions {-1, 0, +1} clipped at the ends; its reward features
are its own states (``features.kind``). Expert: the same corridor with ``lanes`` parallel lanes, 9 actions, seen
through DIFFERENT coordinates: its position mirrored and scaled, x_1 = (L + 1 - y) * scale, and its lane x_2.
The expert's reward is 1 at the goal position in every lane, so the lane carries no information about the goal,
and the learner must find through the paired samples that its y = L + 1 - x_1 / scale.

Paired samples: y uniform over the agent's positions (with replacement), x = (mirrored y, a uniform lane).
Metrics per condition: ``goal_reached`` (the share of start positions whose greedy rollout under the estimated
reward ends at the true goal) and ``terminal_position`` (the position of the highest estimated reward).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxal import rules
from jaxal.config import ConfigError, Settings, validate_common
from jaxal.core import features, mdp, metrics
from jaxal.domains.base import Domain, DomainSpec, TableSpec


@dataclass(frozen=True)
class Config:
    """``domain.*`` keys of the corridor (jaxal_example_domain/configs/domain/corridor.yaml), with their rules."""

    name: str = "corridor"
    length: int = rules.field(9, rules.at_least(2))
    lanes: int = rules.field(2, rules.at_least(1))
    scale: float = rules.field(0.5, rules.Rule(lambda v: rules.real_in(v, 1e-3, 1e3), "a number in [0.001, 1000]"))
    goals: tuple[int, ...] = rules.field(  # each a position in 1..length: validate
        (2, 7),
        rules.non_empty("a non-empty list of positions"),
        rules.no_repeats("no repeated goal (each goal is a table column)"),
    )
    n_paired: int = 30  # n_paired, n_demos, horizon: config.validate_common
    n_demos: int = 10
    horizon: int = 20


def validate(s: Settings) -> None:
    """The shared rules and the Config's field rules (``validate_common``), then the one cross-field rule."""
    d = s.domain
    sweep = s.experiment.sweep.n_paired
    validate_common(s, max(sweep) if sweep else d.n_paired, d.n_demos, d.horizon)
    for g in d.goals:
        if isinstance(g, bool) or not isinstance(g, int) or not 1 <= g <= d.length:
            raise ConfigError("domain.goals", g, f"positions in 1..{d.length} (domain.length)")


class CorridorParams(NamedTuple):
    """The corridor's arrays (built once per configuration)."""

    expert_next: jax.Array  # [L * lanes, 9] int32
    expert_features: jax.Array  # [L * lanes, 2] (mirrored, scaled position; lane), float32
    expert_opt_mask: jax.Array  # [C, L * lanes, 9] bool: optimal expert actions per goal
    agent_next: jax.Array  # [L, 3] int32
    agent_features: jax.Array  # [L, 1] position 1..L, float32
    agent_opt_mask: jax.Array  # [C, L, 3] bool
    agent_goal: jax.Array  # [C] int32, the true goal state
    psi_table: jax.Array  # [L, K] reward features of every agent state


@functools.partial(jax.jit, static_argnames=("n_sweeps",))
def _optimal_masks(next_state, rewards, gamma, n_sweeps):
    """Optimal actions (uniform tie-breaking) for each reward row of ``rewards`` [C, S]."""

    def one(reward):
        V, _ = mdp.value_iteration(next_state, reward, gamma, n_sweeps)
        return mdp.near_optimal_actions(mdp.bellman_q(next_state, reward, V, gamma))

    return jax.lax.map(one, rewards)


def build(s: Settings) -> Domain:
    """The corridor as a ``jaxal.domains.base.Domain``."""
    d, kind = s.domain, s.features.kind
    ex_next, ex_coords, _ = mdp.grid_next_state((d.length, d.lanes))  # C order: state = position * lanes + lane
    ag_next, ag_coords, stay = mdp.grid_next_state((d.length,))
    position = ag_coords[:, 0] + 1  # 1..L
    expert_features = np.stack([(d.length - ex_coords[:, 0]) * d.scale, ex_coords[:, 1] + 1], axis=1)
    goals = np.asarray(d.goals, np.int64) - 1
    gamma = jnp.asarray(s.reirl.gamma, jnp.float32)
    expert_reward = jnp.asarray(ex_coords[None, :, 0] == goals[:, None], jnp.float32)  # any lane at the goal
    agent_reward = jnp.asarray(ag_coords[None, :, 0] == goals[:, None], jnp.float32)
    agent_features = jnp.asarray(position[:, None], jnp.float32)
    fmap = features.FeatureMap(agent_features, jnp.asarray(s.features.rbf_width, jnp.float32))
    params = CorridorParams(
        expert_next=jnp.asarray(ex_next),
        expert_features=jnp.asarray(expert_features, jnp.float32),
        expert_opt_mask=_optimal_masks(jnp.asarray(ex_next), expert_reward, gamma, s.vi.n_sweeps),
        agent_next=jnp.asarray(ag_next),
        agent_features=agent_features,
        agent_opt_mask=_optimal_masks(jnp.asarray(ag_next), agent_reward, gamma, s.vi.n_sweeps),
        agent_goal=jnp.asarray(goals, jnp.int32),
        psi_table=jax.vmap(lambda y: features.psi(kind, fmap, y))(agent_features),
    )
    n_agent, n_expert, lanes = d.length, d.length * d.lanes, d.lanes
    horizon, n_demos, n_samples, n_sweeps, tol = d.horizon, d.n_demos, s.reirl.n_samples, s.vi.n_sweeps, s.vi.tol

    def paired_samples(p: CorridorParams, key, n_max):
        k_y, k_lane = jax.random.split(key)
        y_idx = jax.random.randint(k_y, (n_max,), 0, n_agent, jnp.int32)
        lane = jax.random.randint(k_lane, (n_max,), 0, lanes, jnp.int32)
        return p.expert_features[y_idx * lanes + lane], p.agent_features[y_idx]

    def walk(key, next_state, mask, n_states, n):
        k_start, k_walk = jax.random.split(key)
        starts = jax.random.randint(k_start, (n,), 0, n_states, jnp.int32)
        return mdp.sample_trajectories(k_walk, next_state, mask, starts, horizon)

    def expert_demos(p: CorridorParams, key, c):
        return p.expert_features[walk(key, p.expert_next, p.expert_opt_mask[c], n_expert, n_demos)]

    def agent_demos(p: CorridorParams, key, c, kind_: str):
        mask = p.agent_opt_mask[c] if kind_ == "optimal" else jnp.ones_like(p.agent_opt_mask[c])
        return walk(key, p.agent_next, mask, n_agent, n_demos)

    def reirl_samples(p: CorridorParams, key):
        return walk(key, p.agent_next, jnp.ones(p.agent_next.shape, bool), n_agent, n_samples)

    def trajectory_features(p: CorridorParams, obs, gamma):
        counts = mdp.discounted_visit_counts(obs, n_agent, gamma)
        return counts if kind == "onehot" else counts @ p.psi_table

    def evaluate(p: CorridorParams, c, theta, theta_half, gamma):
        reward = p.psi_table @ theta
        ties = metrics.argmax_ties(reward)
        V, residual, vi_sweeps = mdp.solve_values(p.agent_next, reward, gamma, n_sweeps, tol)
        policy = mdp.greedy_policy(mdp.bellman_q(p.agent_next, reward, V, gamma), stay)
        final = mdp.rollout(mdp.policy_successor(p.agent_next, policy), jnp.arange(n_agent), horizon)
        return {
            "goal_reached": jnp.mean((final == p.agent_goal[c]).astype(reward.dtype)),
            "terminal_position": metrics.tied_mean(p.agent_features, reward)[0],
            "constant_reward": jnp.all(ties),
            "argmax_stable": jnp.all(ties == metrics.argmax_ties(p.psi_table @ theta_half)),
            "vi_residual": residual,
            "vi_sweeps": vi_sweeps,
        }

    return Domain(
        name="corridor",
        condition_labels=tuple(f"y={g}" for g in d.goals),
        condition_has_truth=tuple(True for _ in d.goals),
        feature_kind=kind,
        feature_map=fmap,
        params=params,
        paired_samples=paired_samples,
        expert_demos=expert_demos,
        agent_demos=agent_demos,
        reirl_samples=reirl_samples,
        trajectory_features=trajectory_features,
        evaluate=evaluate,
    )


def tables(s: Settings) -> list:
    """One table: the share of starts that reach the goal, and where the estimated reward peaks."""
    return [
        TableSpec("corridor", "Corridor: greedy rollouts reaching the true goal (share of starts) and the position "
                  "of the highest estimated reward", ("goal_reached", "terminal_position"),
                  {"goal_reached": "reached", "terminal_position": "argmax y"}, 2),
    ]


SPEC = DomainSpec(
    name="corridor",
    Config=Config,
    validate=validate,
    build=build,
    tables=tables,
    config_dir="pkg://jaxal_example_domain.configs",
)
