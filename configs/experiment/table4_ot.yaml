# @package _global_
# The link arms (Table IV's task) beyond the paper: Proposed against Proposed (OT) for 3..48 paired samples with
# 0, 200 and 500 unpaired postures per space coupled by fused Gromov-Wasserstein (docs/alignment.md, "On the other
# domains"), all in ONE jitted batch: python -m jaxal domain=linkarms experiment=table4_ot
defaults:
  - default
experiment:
  name: table4_ot
  methods: [Proposed, "Proposed (OT)"]
  sweep:
    n_paired: [3, 5, 10, 48]
    n_unpaired: [0, 200, 500]
alignment:
  kind: fgw
