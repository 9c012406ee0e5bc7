"""The link-arms domain's one params pytree (paper sec. IV-B): the allowed-state tables, the paired samples, the
goals and what depends on them and gamma (the optimal policies, the expert's tip direction), and psi.

The tables come from float64 NumPy built once (``transitions.build_tables``); the params hold them as jnp arrays
that the engine batches over. Indices refer to ALLOWED states unless said otherwise.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxal.config import Settings
from jaxal.core import features, tabular
from jaxal.core.tabular import TabularMDP
from jaxal.domains import tabular as domain_tabular
from jaxal.domains.linkarms.geometry import (
    AGENT_STAY,
    angle_to_bin,
    end_effector_direction,
    features_from_bins,
    state_index,
)
from jaxal.domains.linkarms.pairs import basic_pair_bins
from jaxal.domains.linkarms.transitions import allowed_index, build_tables


class ArmsParams(NamedTuple):
    """Arrays of the link-arms domain (sec. IV-B); indices refer to ALLOWED states unless said otherwise.

    The fields ``expert``, ``agent``, ``expert_opt_mask``, ``agent_opt_mask`` and ``psi_table`` are the ones
    ``jaxal.domains.tabular.tabular_domain`` reads. Labels are module constants, so that no Python value becomes a
    traced leaf.
    """

    agent: TabularMDP  # 3344 allowed postures, 27 actions (stay: AGENT_STAY), y(s) = the end points
    #   (x1, y1, x2, y2, x3, y3) float32, d_0 uniform (the demonstrations' and REIRL samples' starts)
    agent_states: jax.Array  # [S_agent, 3] int32, bin index of each link
    expert: TabularMDP  # 240 allowed postures, 9 actions, x(s) = the end points (x1, y1, x2, y2) float32
    expert_states: jax.Array  # [S_expert, 2] int32
    expert_goal: jax.Array  # [C] int32, expert goal state per condition (C = 2 in the paper)
    agent_goal: jax.Array  # [C] int32, true agent goal per condition, -1 where there is none (b)
    agent_init: jax.Array  # [] int32, agent initial state for evaluation, (-pi/2, -pi/2, -pi/2)
    pair_x: jax.Array  # [48, 4] float32, expert features of the paired samples (Fig. 3, left)
    pair_y: jax.Array  # [48, 6] float32, agent features of the paired samples (Fig. 3, right)
    pair_expert: jax.Array  # [48] int32, expert state of each pair
    pair_agent: jax.Array  # [48] int32, agent state of each pair
    pair_posture: jax.Array  # [48] int32, basic posture 0/1/2 (bend 0, +pi/2, -pi/2) of each pair
    expert_opt_mask: jax.Array  # [C, S_expert, 9] bool, optimal expert actions (uniform tie-breaking)
    agent_opt_mask: jax.Array  # [C, S_agent, 27] bool, optimal agent actions; all True without a truth
    expert_direction: jax.Array  # [C] float32, direction atan2(y, x) of the expert goal's tip
    psi_table: jax.Array | None  # [S_agent, K] reward features of every agent state; None for onehot (psi = I)


def _radians(angles):
    return None if angles is None else tuple(float(np.deg2rad(float(a))) for a in angles)


def build_params(s: Settings) -> ArmsParams:
    """Build the link-arms domain's arrays (sec. IV-B); see ``ArmsParams`` for the fields.

    The config's goals and initial posture are absolute link angles in degrees (``None`` for a condition without
    an agent ground truth); the tables are cached, the optimal policies follow the goals and ``reirl.gamma``.
    """
    d = s.domain
    ex, ag = build_tables()
    pe_bins, pa_bins, posture = basic_pair_bins()
    pair_expert = ex.full_to_allowed[state_index(pe_bins)]
    pair_agent = ag.full_to_allowed[state_index(pa_bins)]
    if np.any(pair_expert < 0) or np.any(pair_agent < 0):
        raise ValueError("a paired posture is a forbidden state")
    expert_goal = [allowed_index(ex, _radians(g)) for g in d.expert_goals]
    agent_goal = [-1 if g is None else allowed_index(ag, _radians(g)) for g in d.agent_goals]
    i32 = functools.partial(jnp.asarray, dtype=jnp.int32)
    f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
    agent_features = f32(ag.features)
    expert_goal_a, agent_goal_a = i32(expert_goal), i32(agent_goal)
    gamma = jnp.asarray(s.reirl.gamma, jnp.float32)
    kind = s.features.kind
    if kind == "onehot":
        psi_table = None
    else:
        fmap = feature_map(agent_features, s.features.rbf_width)
        psi_table = jax.vmap(lambda y: features.psi(kind, fmap, y))(agent_features)
    # MCE IRL's model reads prob and d_0 in the reward features' dtype (float32 for one-hot).
    dtype = jnp.float32 if psi_table is None else psi_table.dtype
    agent = tabular.deterministic(ag.next_state, agent_features, stay_action=AGENT_STAY, dtype=dtype)
    expert = tabular.deterministic(ex.next_state, f32(ex.features))
    # Optimal actions; where a condition has no agent ground truth (agent_goal = -1) every action.
    ex_mask, _ = domain_tabular.goal_masks(expert, expert_goal_a, gamma, s.vi.n_sweeps)
    ag_mask, _ = domain_tabular.goal_masks(agent, agent_goal_a, gamma, s.vi.n_sweeps)
    tips = features_from_bins(angle_to_bin(np.deg2rad(np.asarray(d.expert_goals, np.float64))))
    return ArmsParams(
        agent=agent,
        agent_states=i32(ag.states),
        expert=expert,
        expert_states=i32(ex.states),
        expert_goal=expert_goal_a,
        agent_goal=agent_goal_a,
        agent_init=i32(allowed_index(ag, _radians(d.agent_init))),
        pair_x=f32(ex.features[pair_expert]),
        pair_y=f32(ag.features[pair_agent]),
        pair_expert=i32(pair_expert),
        pair_agent=i32(pair_agent),
        pair_posture=i32(posture),
        expert_opt_mask=ex_mask,
        agent_opt_mask=ag_mask,
        expert_direction=jnp.asarray(end_effector_direction(tips), jnp.float32),
        psi_table=psi_table,
    )


def feature_map(agent_features: jax.Array, rbf_width: float) -> features.FeatureMap:
    """psi over the agent arm: onehot over the 3344 allowed states (docs/design.md 3.2), rbf bumps centred on them."""
    return features.FeatureMap(agent_features, jnp.asarray(rbf_width, jnp.float32))
