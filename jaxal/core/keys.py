"""The PRNG keys of a batch: one key per repetition, split into named keys that are never reused.

A repetition's key is reused across conditions, methods and sweep points (common random numbers); a domain that
redraws what the batch drew (e.g. for a figure, or a host stage after the batch) uses these same keys.
"""

from __future__ import annotations

from typing import NamedTuple

import jax


def repetition_keys(seed: int, n_reps: int) -> jax.Array:
    """Per-repetition keys, reused across conditions, methods and sweep points (common random numbers)."""
    return jax.random.split(jax.random.key(seed), n_reps)


class RepetitionKeys(NamedTuple):
    """The named, never reused keys of one repetition (a domain that redraws, e.g. for a figure, what the
    batch drew uses these)."""

    pairs: jax.Array  # paired samples
    centres: jax.Array  # LSCDE kernel centres
    samples: jax.Array  # REIRL's sampled trajectories
    demos: jax.Array  # expert demonstrations
    baselines: jax.Array  # agent-space demonstrations of the Optimal and Random baselines


def repetition_subkeys(key: jax.Array) -> RepetitionKeys:
    """Split one repetition key into its named keys."""
    return RepetitionKeys(*jax.random.split(key, 5))
