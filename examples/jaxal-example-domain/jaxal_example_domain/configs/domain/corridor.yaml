# @package _global_
# The corridor of jaxal_example_domain: `python -m jaxal domain=corridor`. Every key is checked against
# jaxal_example_domain.corridor.Config (its field rules) and validate() at start-up.
domain:
  name: corridor
  length: 9          # agent states 1..length along the corridor
  lanes: 2           # the expert also sees which of these lanes it is in
  scale: 0.5         # the expert's position coordinate: (length + 1 - y) * scale (mirrored, scaled)
  goals: [2, 7]      # true goal position per condition (expert: any lane at that position)
  n_paired: 30
  n_demos: 10
  horizon: 20
