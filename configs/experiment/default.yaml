# @package _global_
# Tables I and II and Fig. 2 (grid), Table IV (arms), Fig. 5 (pendulum) with the paper's settings.
experiment:
  name: tables
  n_reps: 20               # repetitions per condition (sec. IV-A)
  seed: 0
  x64: false               # float64 everywhere (checks); float32 is the default
  methods: [Proposed, "Proposed (density)", LinearRegression, Optimal, Random]
  sweep:
    n_paired: null         # a list sweeps the number of paired samples inside ONE batch
  max_batch: null          # repetitions per chunk when memory is the limit (lax.map)
  devices: "1"             # "auto" or N: shard the repetition axis over devices
  figures: true
