"""Mountain car -> pendulum swing-up: continuous states and actions (paper sec. IV-C, Fig. 5; docs/design.md 4.3).

One role a module, from the bottom up:

  config        ``domain.*`` keys: the decided defaults, the choice lists, ``Config`` and ``validate``
  dynamics      gymnasium's mountain car (expert) and pendulum (agent) as pure steps
  lattices      the RBF lattices over (phi, phi_dot) and the domain's params pytree
  trajectories  expert demonstrations and REIRL's sampled trajectories
  pairs         corresponding points: an expert demonstration and an exploration trajectory, time-normalised
  task          the pendulum as a COPDAC-Q task (``jaxal.core.dpg.DPGTask``)
  copdac        forward RL after the engine's batch: ``forward_rl`` (COPDAC-Q on every estimated reward)
  domain        ``build(settings) -> Domain`` and ``tables``
  plots         ``figures``: Fig. 5, the corresponding points, the estimated rewards

Conventions:
- The pendulum state is kept in gymnasium's convention, ``theta`` = 0 upright, unwrapped. Agent features are
  y = (phi, phi_dot) with phi = wrap(theta - pi) in [-pi, pi) measured from the HANGING position, so the only
  cut sits at upright, where an episode ends: a swing-up never crosses it (one step moves at most
  max_speed * dt = 0.4 rad, less than the 0.5 rad upright window, so no trajectory jumps over the window).
- Reward features (REIRL) and DPG features live on 11 x 11 lattices over phi in [-pi, pi] (the whole circle,
  so states near upright on either side are covered) and phi_dot in [-8, 8] (the speed clip), Gaussian
  widths equal to the lattice spacing per dimension (docs/design.md 3.6).
- Trajectory arrays hold states at t = 0 (the start) .. H - 1; a trajectory that reaches its goal stays
  there (goal absorbing, padded with its final state; docs/design.md 3.3).

The names below are the domain's interface (``Config``, ``validate``, ``build``, ``tables``, ``figures``,
``forward_rl``) and the kernels that tests and scripts use.
"""

from jaxal.domains.base import DomainSpec
from jaxal.domains.mc2pendulum.config import (
    DEMO_HORIZON,
    EXPLORE_POLICIES,
    EXPLORE_SELECT,
    LATTICE,
    MAX_STEPS,
    METHOD_LABELS,
    N_CANDIDATES,
    N_DEMOS,
    N_PAIRS,
    N_REIRL,
    PAIRS_MODES,
    PHI_DOT_RANGE,
    PHI_RANGE,
    REIRL_HORIZON,
    REIRL_STARTS,
    REWARD_NORMS,
    Config,
    DPGConfig,
    validate,
)
from jaxal.domains.mc2pendulum.copdac import (
    CARRY_AXES,
    DPG_STREAM,
    DPGOutcome,
    dpg_chunk_fn,
    dpg_metrics,
    first_below,
    forward_rl,
    greedy_fn,
    greedy_starts_fn,
    run_dpg,
)
from jaxal.domains.mc2pendulum.domain import (
    CONDITION_HAS_TRUTH,
    CONDITION_LABELS,
    TABLE_METRICS,
    build,
    params_from_settings,
    tables,
)
from jaxal.domains.mc2pendulum.dynamics import (
    MountainCarParams,
    MountainCarState,
    PendulumParams,
    PendulumState,
    _normal,
    _uniform,
    angle_normalize,
    default_float,
    expert_action,
    mountain_car_at_goal,
    mountain_car_features,
    mountain_car_step,
    pendulum_features,
    pendulum_init_state,
    pendulum_step,
    pendulum_upright,
)
from jaxal.domains.mc2pendulum.lattices import (
    MC2PendulumParams,
    agent_psi,
    build_params,
    dpg_features,
    lattice,
    lattice_axes,
    lattice_rewards,
    n_dpg_features,
    normalise_reward,
    rbf_features,
    trajectory_features,
)
from jaxal.domains.mc2pendulum.pairs import (
    SHARED_PAIRS_STREAM,
    corresponding_points,
    exploration_torques,
    exploration_trajectory,
    gaussian_torques,
    interpolate_at,
    interpolate_trajectory,
    pair_trajectories,
    paired_samples,
    pairs_key,
    pump_torque,
    redraw_pairs,
    unpaired_draws,
    unpaired_samples,
)
from jaxal.domains.mc2pendulum.plots import (
    METHOD_COLOURS,
    figure_learning,
    figure_pairs,
    figure_reward,
    figures,
)
from jaxal.domains.mc2pendulum.task import (
    PENDULUM_HANDMADE_TASK,
    PENDULUM_TASK,
    PendulumTaskParams,
    estimated_reward,
    eval_start_angles,
    handmade_reward,
)
from jaxal.domains.mc2pendulum.trajectories import (
    Trajectory,
    expert_demos,
    expert_rollout,
    reirl_samples,
)

__all__ = [
    "DEMO_HORIZON",
    "EXPLORE_POLICIES",
    "EXPLORE_SELECT",
    "LATTICE",
    "MAX_STEPS",
    "METHOD_LABELS",
    "N_CANDIDATES",
    "N_DEMOS",
    "N_PAIRS",
    "N_REIRL",
    "PAIRS_MODES",
    "PHI_DOT_RANGE",
    "PHI_RANGE",
    "REIRL_HORIZON",
    "REIRL_STARTS",
    "REWARD_NORMS",
    "Config",
    "DPGConfig",
    "validate",
    "MountainCarParams",
    "MountainCarState",
    "PendulumParams",
    "PendulumState",
    "_normal",
    "_uniform",
    "angle_normalize",
    "default_float",
    "expert_action",
    "mountain_car_at_goal",
    "mountain_car_features",
    "mountain_car_step",
    "pendulum_features",
    "pendulum_init_state",
    "pendulum_step",
    "pendulum_upright",
    "MC2PendulumParams",
    "agent_psi",
    "build_params",
    "dpg_features",
    "lattice",
    "lattice_axes",
    "lattice_rewards",
    "n_dpg_features",
    "normalise_reward",
    "rbf_features",
    "trajectory_features",
    "Trajectory",
    "expert_demos",
    "expert_rollout",
    "reirl_samples",
    "SHARED_PAIRS_STREAM",
    "corresponding_points",
    "exploration_torques",
    "exploration_trajectory",
    "gaussian_torques",
    "interpolate_at",
    "interpolate_trajectory",
    "pair_trajectories",
    "paired_samples",
    "pairs_key",
    "pump_torque",
    "redraw_pairs",
    "unpaired_draws",
    "unpaired_samples",
    "PENDULUM_HANDMADE_TASK",
    "PENDULUM_TASK",
    "PendulumTaskParams",
    "estimated_reward",
    "eval_start_angles",
    "handmade_reward",
    "CARRY_AXES",
    "DPG_STREAM",
    "DPGOutcome",
    "dpg_chunk_fn",
    "dpg_metrics",
    "first_below",
    "forward_rl",
    "greedy_fn",
    "greedy_starts_fn",
    "run_dpg",
    "CONDITION_HAS_TRUTH",
    "CONDITION_LABELS",
    "TABLE_METRICS",
    "build",
    "params_from_settings",
    "tables",
    "METHOD_COLOURS",
    "figure_learning",
    "figure_pairs",
    "figure_reward",
    "figures",
    "SPEC",
]

SPEC = DomainSpec(name="mc2pendulum", Config=Config, validate=validate, build=build, tables=tables, figures=figures,
                  forward_rl=forward_rl)
