# Multirun jobs as local processes through submitit (what SLURM would run, on this machine, no scheduler):
# python -m jaxal -m hydra/launcher=local_submitit ...   (the `cluster` extra). Logs and pickles of each job
# go to ${hydra.sweep.dir}/.submitit/<job id>/.
defaults:
  - submitit_local
timeout_min: 60           # wall-clock limit of each job in minutes
cpus_per_task: 2          # cores per job
gpus_per_node: 0          # GPUs per job (each job sees only its own)
tasks_per_node: 1
mem_gb: 8                 # memory per job in GB
nodes: 1
