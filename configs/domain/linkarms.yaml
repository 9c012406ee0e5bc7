# @package _global_
# 2-link expert -> 3-link agent planar arms, paper sec. IV-B (docs/design.md 4.2; decisions in docs/linkarms.md).
# Angles are absolute link orientations in degrees, on the 16-bin lattice (multiples of 22.5).
domain:
  name: linkarms
  expert_goals: [[90, 90], [45, 90]]      # a) (pi/2, pi/2), b) (pi/4, pi/2): expert reward 1 there
  agent_goals: [[90, 90, 90], null]       # true agent goal per condition; null = no ground truth (b)
  agent_init: [-90, -90, -90]             # start of the greedy rollout for Table IV / Fig. 4
  n_paired: 48             # the 3 x 16 paired postures of Fig. 3 (at most 48); b = min(100, 48) kernels
  n_demos: 30              # expert demonstrations (as sec. IV-A)
  horizon: 50              # demonstration and REIRL-sample horizon H (decided, as the grid)
  eval_steps: 100          # greedy rollout length from agent_init (2 x horizon; terminal_fixed checks it)
  visit_counts: true       # REIRL's F as implicit one-hot visit counts instead of a dense [N, 3344] matrix
reirl:
  ladder_chunk: 1          # F is implicit visit counts: each candidate is a gather, so 4 at once cost more (measured)
