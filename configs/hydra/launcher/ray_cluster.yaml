# Multirun jobs as Ray tasks: python -m jaxal -m hydra/launcher=ray_cluster ...
# Needs `pip install hydra-ray-launcher==1.2.2`, which is NOT in the `cluster` extra: it pins cloudpickle<3
# (downgrading 3.x to 2.2.1) and brings Ray, about 1 GB. Without RAY_ADDRESS a local Ray is started; with
# RAY_ADDRESS=auto (or host:port) the jobs go to an existing Ray cluster, whose nodes need the same environment.
defaults:
  - ray
ray:
  init:
    address: ${oc.env:RAY_ADDRESS,null}   # null = start a local Ray; "auto" = the cluster this node belongs to
  remote:
    num_cpus: 2           # cores reserved per job
    num_gpus: 0           # GPUs per job (Ray sets CUDA_VISIBLE_DEVICES for each)
    max_calls: 1          # one job per worker process, so each starts a fresh JAX (no state between jobs)
