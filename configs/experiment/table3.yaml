# @package _global_
# Table III: policy loss at goal (12,12,12) for 10..200 paired samples, all in ONE jitted batch.
defaults:
  - default
experiment:
  name: table3
  methods: [Proposed, "Proposed (per-dim)"]
  sweep:
    n_paired: [10, 25, 50, 100, 150, 200]
domain:
  goals: [[12, 12, 12]]
reirl:
  ladder_chunk: 1          # one REIRL instance per (sweep point, repetition) accepts t0 mostly: 1 at a time is faster (10.3 vs 11.1 s)
