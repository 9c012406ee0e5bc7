# @package _global_
# 3D -> 2D grid world, paper sec. IV-A (docs/design.md 4.1).
domain:
  name: grid3d2d
  expert_shape: [15, 15, 15]
  agent_shape: [15, 15]
  goals: [[7, 7, 7], [12, 12, 3], [12, 12, 12]]   # expert goal x^g per condition; agent goal = first two
  n_paired: 100            # paired samples n_c
  n_demos: 30              # expert demonstrations
  horizon: 50              # demonstration and REIRL-sample horizon H (decided)
