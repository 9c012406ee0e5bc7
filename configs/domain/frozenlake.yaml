# @package _global_
# An expert on a metric grid (metres, rotated 30 degrees, 0.5 m a cell; deterministic moves) -> a learner on
# gymnasium's FrozenLake-v1 8x8, slippery (jaxal/domains/frozenlake.py; docs/gymnasium.md).
domain:
  name: frozenlake
  map_name: 8x8            # FrozenLake-v1's map: 4x4 | 8x8
  is_slippery: true        # each move slips to either side with probability 1/3
  goals: [[0, 7], [4, 0], [5, 7]]   # [row, col] from 0, not a hole; the learner's truth: "reach that cell"
  expert_cell_m: 0.5       # the expert's metres per cell
  expert_angle_deg: 30.0   # the expert frame's rotation
  eval_steps: 100          # success: the goal reached within this many steps (FrozenLake-v1's episode limit)
  n_paired: 60             # paired samples n_c (cells seen by both)
  n_demos: 30              # expert demonstrations
  horizon: 40              # demonstration and REIRL-sample horizon H
experiment:
  n_reps: 10
  methods: [Proposed, LinearRegression, Optimal, Random]
