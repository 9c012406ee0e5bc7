# @package _global_
# Table III extended beyond the paper: policy loss at goal (12,12,12) for 0..25 paired samples with 0, 200 and 500
# unpaired samples per space coupled by fused Gromov-Wasserstein (Proposed (OT), docs/alignment.md), all in ONE
# jitted batch: python -m jaxal domain=grid3d2d experiment=table3_ot
defaults:
  - default
experiment:
  name: table3_ot
  methods: [Proposed, "Proposed (OT)"]
  sweep:
    n_paired: [0, 3, 5, 10, 25]
    n_unpaired: [0, 200, 500]
domain:
  goals: [[12, 12, 12]]
alignment:
  kind: fgw
reirl:
  ladder_chunk: 1          # as Table III: one REIRL instance per (sweep point, repetition)
