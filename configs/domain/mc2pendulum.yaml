# @package _global_
# Mountain car -> pendulum swing-up, paper sec. IV-C and Fig. 5 (docs/design.md 4.3; decisions in docs/mc2pendulum.md).
domain:
  name: mc2pendulum
  n_paired: 100             # K corresponding points from one expert demo and one exploration trajectory
  n_demos: 30               # expert demonstrations, each until the goal, then padded with the goal state
  horizon: 200              # demonstration and REIRL-sample horizon H
  pairs: per_trial          # per_trial: each trial draws its own two trajectories | shared: drawn once
  explore_policy: pump      # pump: u = u_max sign(phi_dot) + N(0, pump_sd^2) | gaussian: N(0, sigma^2) torques
  explore_pump_sd: 1.0      # pump: sd of the noise added to the pumping torque
  explore_sigma: 2.0        # gaussian: exploration torque sd (clipped to +-2 by the pendulum)
  explore_corr: 0.0         # gaussian: AR(1) correlation of the exploration noise; 0 = i.i.d.
  explore_candidates: 128   # exploration rollouts tried at once; the first that reaches upright is used
  explore_max_steps: 500
  explore_select: first     # first | shortest
  reirl_start: hanging      # REIRL's uniform-torque samples start hanging at rest (d_0) | uniform
  upright_tol: 0.25         # rad: the episode ends within this of upright
  lattice: 11               # 11 x 11 RBF lattice over [-pi, pi] x [-8, 8], widths = spacing
  dpg:
    n_episodes: 1000
    max_steps: 500
    sigma_b: 1.0            # behaviour-policy noise sd (fixed)
    a_theta: 0.1            # actor step
    a_w: 0.03               # advantage-critic step
    a_v: 0.03               # value-baseline step
    gamma: 0.98
    chunk: 50               # episodes per jitted call; progress after each
    window: 50              # moving average of the learning curves (paper: 50)
    threshold: 200.0        # first_below_episode: first episode whose moving average is below this
    project_actor: true     # projected actor step (docs/design.md 3.6); false = the literal update
    reward_norm: maxabs     # maxabs: R / max|R| on the lattice | shifted: (R - max) / (max - min)
    eval_starts: 16         # starts_success_share: final greedy policy from this many angles at rest
lscde:
  standardize: true         # p spans 1.8, v spans 0.14: fit LSCDE on standardised features (docs/design.md 3.1)
features:
  kind: rbf                 # reward features: the RBF lattice in the pendulum's (phi, phi_dot)
experiment:
  n_reps: 5                 # trials per mapping (sec. IV-C)
  methods: [Proposed, "Proposed (per-dim)", LinearRegression]   # labelled LSCDE, LSCDE (per-dim), LinearRegression
