# @package _global_
# Demonstration and REIRL-sample horizon H = 25, 50, 100: python -m jaxal -m +sweep=horizon
# H sets the length of every trajectory (a Static value), so each one is its own compiled job, not a batch axis.
hydra:
  sweeper:
    params:
      domain.horizon: 25,50,100
