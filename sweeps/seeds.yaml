# @package _global_
# Five master seeds, one Hydra job (and run directory) each: python -m jaxal -m +sweep=seeds
# Each job is the whole batch of its experiment (all conditions, methods, sweep points and repetitions) with
# its own experiment.seed, so the jobs are independent replications. Gather them with
# python -m jaxal.collect <multirun dir>.
hydra:
  sweeper:
    params:
      experiment.seed: 0,1,2,3,4
