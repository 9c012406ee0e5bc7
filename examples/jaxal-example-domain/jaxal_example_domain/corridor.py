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

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxal import rules
from jaxal.config import ConfigError, Settings, validate_common
from jaxal.core import features, mdp, metrics, tabular
from jaxal.core.tabular import TabularMDP
from jaxal.domains.base import Domain, DomainSpec, TableSpec
from jaxal.domains.tabular import Evaluation, tabular_domain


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
    """The corridor's arrays: the fields ``tabular_domain`` reads, and the true goals."""

    expert: TabularMDP  # L * lanes states, 9 actions; x(s) = (mirrored, scaled position; lane)
    expert_opt_mask: jax.Array  # [C, L * lanes, 9] bool: optimal expert actions per goal
    agent: TabularMDP  # L states, 3 actions; y(s) = position 1..L
    agent_opt_mask: jax.Array  # [C, L, 3] bool
    psi_table: jax.Array  # [L, K] reward features of every agent state
    agent_goal: jax.Array  # [C] int32, the true goal state


def build(s: Settings) -> Domain:
    """The corridor: its tables, paired samples and metrics; ``tabular_domain`` writes the rest."""
    d, gamma = s.domain, jnp.asarray(s.reirl.gamma, jnp.float32)
    ex_next, ex_coords, _ = mdp.grid_next_state((d.length, d.lanes))  # C order: state = position * lanes + lane
    ag_next, ag_coords, stay = mdp.grid_next_state((d.length,))
    expert = tabular.deterministic(ex_next, jnp.asarray(
        np.stack([(d.length - ex_coords[:, 0]) * d.scale, ex_coords[:, 1] + 1], axis=1), jnp.float32))
    agent = tabular.deterministic(ag_next, jnp.asarray(ag_coords + 1, jnp.float32), stay_action=stay)
    goals = np.asarray(d.goals, np.int64) - 1
    rewards = [jnp.asarray(coords[None, :, 0] == goals[:, None], jnp.float32) for coords in (ex_coords, ag_coords)]
    fmap = features.FeatureMap(agent.state_features, jnp.asarray(s.features.rbf_width, jnp.float32))
    params = CorridorParams(
        expert=expert, expert_opt_mask=tabular.optimal_masks(expert, rewards[0], gamma, s.vi.n_sweeps)[0],
        agent=agent, agent_opt_mask=tabular.optimal_masks(agent, rewards[1], gamma, s.vi.n_sweeps)[0],
        psi_table=jax.vmap(lambda y: features.psi(s.features.kind, fmap, y))(agent.state_features),
        agent_goal=jnp.asarray(goals, jnp.int32))

    def paired_samples(p: CorridorParams, key, n_max):
        k_y, k_lane = jax.random.split(key)
        y_idx = jax.random.randint(k_y, (n_max,), 0, d.length, jnp.int32)
        lane = jax.random.randint(k_lane, (n_max,), 0, d.lanes, jnp.int32)
        return p.expert.state_features[y_idx * d.lanes + lane], p.agent.state_features[y_idx]

    def corridor_metrics(p: CorridorParams, c, ev: Evaluation):
        final = tabular.final_states(p.agent, ev.policy, d.horizon)
        return {"goal_reached": jnp.mean((final == p.agent_goal[c]).astype(ev.reward.dtype)),
                "terminal_position": metrics.tied_mean(p.agent.state_features, ev.reward)[0]}

    return tabular_domain(s, name="corridor", params=params, condition_labels=tuple(f"y={g}" for g in d.goals),
                          feature_map=fmap, paired_samples=paired_samples, metrics_of=corridor_metrics)


def tables(s: Settings) -> list:
    """One table: the share of starts that reach the goal, and where the estimated reward peaks."""
    return [
        TableSpec("corridor", "Corridor: greedy rollouts reaching the true goal (share of starts) and the position "
                  "of the highest estimated reward", ("goal_reached", "terminal_position"),
                  {"goal_reached": "reached", "terminal_position": "argmax y"}, 2),
    ]


SPEC = DomainSpec(name="corridor", Config=Config, validate=validate, build=build, tables=tables,
                  config_dir="pkg://jaxal_example_domain.configs")
