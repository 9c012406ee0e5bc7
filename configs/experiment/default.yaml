# @package _global_
# Tables I and II and Fig. 2 (grid), Table IV (arms), Fig. 5 (pendulum) with the paper's settings.
experiment:
  name: tables
  # n_reps and methods are set in config.yaml (the base) so that a domain config can override them
  # (mc2pendulum: 5 trials, two mappings); a named experiment (table3) overrides both.
  seed: 0
  x64: false               # float64 everywhere (checks); float32 is the default
  sweep:
    n_paired: null         # a list sweeps the number of paired samples inside ONE batch
  max_batch: null          # repetitions per chunk (one call each, one progress line each)
  repetitions: loop        # loop: a repetition's numbers depend on its key only | vmap: faster on a GPU
  devices: "1"             # "auto" or N: shard the repetition axis over devices
  figures: true
  figure_format: png       # png | pdf | svg
