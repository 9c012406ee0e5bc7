# Multirun jobs on a SLURM cluster through submitit: one job array per sweep.
#   python -m jaxal -m hydra/launcher=slurm hydra.launcher.partition=gpu experiment.seed=0,1,2,3
# Needs the `cluster` extra on the login node and on the compute nodes (the same environment: submitit
# pickles the job and runs it with the submitting Python). What a user sets (hydra.launcher.<key>=...):
defaults:
  - submitit_slurm
partition: null           # SLURM partition (sbatch --partition); null = the cluster's default
account: null             # sbatch --account, where the cluster bills by account
qos: null
timeout_min: 60           # wall-clock limit per job, minutes (sbatch --time)
cpus_per_task: 4          # cores per job (XLA's CPU thread pool uses them all)
gpus_per_node: 0          # GPUs per job: 1 for a GPU run (experiment.devices=auto then uses them)
tasks_per_node: 1         # keep 1: a jaxal run is one process
mem_gb: 16                # memory per job in GB (sbatch --mem)
nodes: 1
array_parallelism: 64     # jobs of the array running at once
constraint: null          # e.g. a GPU type
additional_parameters: {} # any other sbatch option, e.g. {mail-type: END}
# Commands run in the batch script before the job. Put the persistent compilation cache on a shared file system
# so that jobs of the same shapes compile once, and load the modules your cluster needs.
setup:
  - export JAXAL_CACHE_DIR=${oc.env:JAXAL_CACHE_DIR,${oc.env:HOME,.}/.cache/jaxal/jax}
