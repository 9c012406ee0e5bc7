# jaxal: top-level config. Choose a domain with `domain=<name>` and an experiment with `experiment=<name>`.
# Every key is validated at start-up against the dataclasses in jaxal/config.py (and the domain's Config).
defaults:
  - _self_
  - domain: grid3d2d
  - experiment: default
  - override hydra/job_logging: jaxal   # configs/hydra/job_logging/jaxal.yaml
  - override hydra/sweeper: jaxal       # configs/hydra/sweeper/jaxal.yaml: a failed job does not end the sweep

experiment:                 # base values; configs/experiment/<name>.yaml sets the rest of this section
  n_reps: 20                # repetitions per condition (sec. IV-A); a domain config may override it
  methods: [Proposed, "Proposed (density)", "Proposed (per-dim)", LinearRegression, Optimal, Random]   # likewise
lscde:
  n_kernels: 100            # b = min(n_kernels, n_paired) Gaussian kernels (paper sec. IV-A)
  n_folds: 5                # five-fold cross-validation (sec. IV-A)
  sigma_grid: ${logspace:-1.5,1.5,9}    # Gaussian width candidates (docs/design.md 3.1)
  lambda_grid: ${logspace:-3,1,9}       # ridge regulariser candidates
  score: nll                # held-out -mean log p(y|x) (reference code default) | squared
  cv_mask_heldout_centres: false        # reference behaviour: centres drawn once from all samples
  standardize: false        # fit in raw units (grid, arms); true for mountain car -> pendulum
  bandwidth: shared         # Proposed rows: shared (eq. 5, one sigma) | per_dim (per-dimension widths by CV)
  per_dim_passes: 6         # per-dimension search: passes over the coordinates (log widths, log lambda)
  per_dim_step: 0.5         # its first step, in decades (doubled after a move, halved after a miss both ways)
  per_dim_tol: 0.05         # a coordinate whose step fell below this many decades is done
  per_dim_scale_range: [0.1, 10000]     # bounds of the scales sigma_d / sigma* (the shared optimum's width)
reirl:
  gamma: 0.98               # discount rate (sec. IV-A)
  epsilon: 0.05             # feature-matching margin (sec. IV-A)
  n_samples: 1000           # sampled trajectories in the agent MDP (decided, docs/design.md 3.3)
  n_iters: 1000             # cap on the (accelerated) proximal gradient iterations
  step_size: 1.0            # initial step t0 of the backtracking line search
  max_backtracks: 12        # halvings of t0 at most per iteration
  ladder_chunk: 4           # line-search candidates evaluated per product (speed only; same ladder)
  tol: 1.0e-5               # stop when the proximal-gradient norm <= tol |f_hat| (bounded dual)
  direction_tol: 1.0e-3     # ... or when theta/|theta| moved <= this over a window (unbounded dual)
  window: 25                # iterations between direction checks
  accelerate: true          # FISTA with adaptive restart; false = plain proximal gradient
  until_converged: true     # false: exactly n_iters iterations (the fixed-count algorithm)
  batch_layout: auto        # how vmapped instances sharing F run: auto | fold | fold_inner | map (speed only)
irl:
  solvers: [reirl]          # reward estimators: reirl | mce (MCE IRL, tabular domains; rows "<method> [MCE]")
  mce_n_iters: 1000         # cap on MCE IRL's iterations
  mce_tol: 1.0e-3           # stop when the proximal-gradient norm <= tol |f_hat|
  mce_learning_rate: 0.3    # the optimiser's step
  mce_optimizer: fista      # fista (accelerated proximal gradient) | sgd (proximal gradient) | adam
  mce_direction_tol: 1.0e-3 # stop when theta / |theta| moved <= this over 25 iterations (an unbounded dual); 0: off
  mce_penalty: l1           # l1: reirl.epsilon |theta|_1 (REIRL's margin) | l2: reirl.epsilon |theta|^2 / 2 | none
mapping:
  expectation: mean         # mean: psi(E[y|x]) (Algorithm 1) | density: E_{p(y|x)} psi(y)
features:
  kind: onehot              # reward features psi: onehot | identity | rbf
  rbf_width: 1.0            # width of rbf bumps (grid and arms)
vi:
  n_sweeps: 1000            # cap on the value-iteration sweeps
  tol: 1.0e-6               # stop when max|V_n - V_n-1| <= tol max|V_n| (sweeps used reported)
alignment:                  # coupling of unpaired samples (docs/alignment.md), used by the method "Proposed (OT)"
  kind: none                # none (no coupling) | gw (Gromov-Wasserstein) | fgw (fused with the paired anchors)
  n_unpaired: 500           # unpaired samples per space and repetition (experiment.sweep.n_unpaired sweeps it)
  epsilon: 0.01             # entropic regulariser, in units of the normalised costs
  fused_penalty: 1.0        # weight of the anchor term beside the GW term (fgw)
  top_k: 3                  # pairs read off each unpaired expert sample's row of the plan
  n_iters: 50               # cap on GW's outer iterations
  min_iters: 5              # outer iterations always run
  tol: 1.0e-4               # stop when the linearised cost changes by <= tol (relative)
  sinkhorn_iters: 2000      # cap on each inner Sinkhorn solve
  sinkhorn_tol: 1.0e-3      # Sinkhorn's marginal error at which an inner solve has converged

hydra:
  job:
    name: jaxal
    chdir: false
  callbacks:
    failed_jobs:            # a multirun reports its failed jobs in one line and exits non-zero (jaxal/cli.py)
      _target_: jaxal.cli.FailedJobs
