# Hydra's basic sweeper (the same params, max_batch_size, job order and numbers), except that a failed job does not
# end the sweep: each failed job is reported to Hydra as FAILED (its JobReturn), every other job still runs, and the
# multirun ends with one line naming the failed jobs (exit code 1). hydra_plugins/jaxal_sweeper/jaxal_sweeper.py.
_target_: hydra_plugins.jaxal_sweeper.jaxal_sweeper.JaxalSweeper
max_batch_size: null      # jobs per batch given to the launcher (null: all of them)
params: null              # key: values of the sweep (a sweep file's hydra.sweeper.params)
