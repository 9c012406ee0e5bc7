# Multirun jobs as local processes with joblib (loky): python -m jaxal -m hydra/launcher=local_joblib ...
# Needs the `cluster` extra (pip install -e ".[cluster]"). Each job is a fresh process (no fork after JAX) with
# its own compile, read from / written to the persistent compilation cache (JAXAL_CACHE_DIR, shared by all jobs).
# Every job's XLA uses all cores, so more parallel jobs than cores only adds contention.
defaults:
  - joblib
n_jobs: 2                 # parallel jobs; -1 = one per core. Set it to the number of cores (or of GPUs)
prefer: processes
verbose: 0
