"""Link arms: a 2-link expert, a 3-link agent (paper sec. IV-B, Table IV, Figs. 3-4; docs/design.md 4.2).

One role a module, from the bottom up:

  geometry     the 16-bin angle lattice, state and action indices, forward kinematics, the forbidden-state test
  transitions  the next-state tables over allowed states (built once, float64 NumPy)
  pairs        the 48 paired samples of Fig. 3, and unpaired draws of their postures (coupling)
  config       ``domain.*`` keys: ``Config`` and ``validate``
  params       ``ArmsParams``, the domain's one params pytree, and ``build_params(settings)``
  domain       ``build(settings) -> Domain`` (the evaluation of a learned reward) and ``tables``
  plots        ``figures``: Figs. 3 and 4

Everything but the evaluation is built once, when the domain is built: state enumeration, kinematics, the
forbidden set and the tables in float64 NumPy, then held as jnp arrays in ``ArmsParams``.

The names below are the domain's interface (``Config``, ``validate``, ``build``, ``tables``, ``figures``) and the
helpers that tests and scripts use.
"""

from jaxal.domains.base import DomainSpec
from jaxal.domains.linkarms.config import (
    CONDITION_HAS_TRUTH,
    CONDITION_LABELS,
    LATTICE_DEG,
    Config,
    degrees_text,
    validate,
)
from jaxal.domains.linkarms.domain import (
    DIRECTION_TOL,
    END_LABELS,
    END_METRICS,
    HALF_BIN,
    NOTE_ENDS,
    PAPER_GOAL_A,
    PAPER_INIT,
    build,
    condition_labels,
    tables,
)
from jaxal.domains.linkarms.geometry import (
    AGENT_LINKS,
    AGENT_STAY,
    BIN_WIDTH,
    EXPERT_LINKS,
    EXPERT_STAY,
    FOLD_BINS,
    INTERSECT_TOL,
    N_BINS,
    action_deltas,
    all_states,
    angle_to_bin,
    angles_from_features,
    bin_to_angle,
    circular_mean,
    end_effector_direction,
    end_points,
    features_from_angles,
    features_from_bins,
    folded,
    forbidden,
    segments_intersect,
    state_index,
    stay_action,
    wrap_angle,
)
from jaxal.domains.linkarms.pairs import BASIC_BENDS, N_PAIRS, basic_pair_bins, paired_samples, unpaired_samples
from jaxal.domains.linkarms.params import ArmsParams, build_params, feature_map
from jaxal.domains.linkarms.plots import (
    POSTURE_COLOURS,
    POSTURE_NAMES,
    figure_condition,
    figures,
    plot_pairs,
    plot_postures,
    terminal_angles,
)
from jaxal.domains.linkarms.transitions import ArmTables, allowed_index, arm_tables, build_tables, raw_next_table

__all__ = [
    "CONDITION_HAS_TRUTH",
    "CONDITION_LABELS",
    "LATTICE_DEG",
    "Config",
    "degrees_text",
    "validate",
    "DIRECTION_TOL",
    "END_LABELS",
    "END_METRICS",
    "HALF_BIN",
    "NOTE_ENDS",
    "PAPER_GOAL_A",
    "PAPER_INIT",
    "build",
    "condition_labels",
    "tables",
    "AGENT_LINKS",
    "AGENT_STAY",
    "BIN_WIDTH",
    "EXPERT_LINKS",
    "EXPERT_STAY",
    "FOLD_BINS",
    "INTERSECT_TOL",
    "N_BINS",
    "action_deltas",
    "all_states",
    "angle_to_bin",
    "angles_from_features",
    "bin_to_angle",
    "circular_mean",
    "end_effector_direction",
    "end_points",
    "features_from_angles",
    "features_from_bins",
    "folded",
    "forbidden",
    "segments_intersect",
    "stay_action",
    "state_index",
    "wrap_angle",
    "BASIC_BENDS",
    "N_PAIRS",
    "basic_pair_bins",
    "paired_samples",
    "unpaired_samples",
    "ArmsParams",
    "build_params",
    "feature_map",
    "POSTURE_COLOURS",
    "POSTURE_NAMES",
    "figure_condition",
    "figures",
    "plot_pairs",
    "plot_postures",
    "terminal_angles",
    "ArmTables",
    "allowed_index",
    "arm_tables",
    "build_tables",
    "raw_next_table",
    "SPEC",
]

SPEC = DomainSpec(name="linkarms", Config=Config, validate=validate, build=build, tables=tables, figures=figures)
