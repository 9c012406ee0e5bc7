"""Chunked compile-and-run: a jitted function compiled once per chunk shape, then called on the chunks of its keys
one after another, each chunk's outputs brought to the host before the next starts.

Both long loops of a run use it: the batch (``jaxal.engine.batch``: chunks of repetition keys, each call
independent) and forward RL (``jaxal.domains.mc2pendulum.copdac``: chunks of episode keys, a learning carry
threaded from one call to the next). The chunks are driven from the host rather than by a host callback inside
the compiled program, because JAX's persistent compilation cache does not store programs that hold host
callbacks: a logged scan over chunks recompiled every run. Between chunks the caller's ``after`` reports
progress (``jaxal.progress`` for the batch, the moving average of the episodes for forward RL).

``chunk_size`` picks about a tenth of the repetitions a chunk, never fewer than 2 unless ``experiment.max_batch``
asks for fewer (a call's overhead is then shared). Under ``experiment.repetitions=loop`` the chunking changes no
number (tests/test_experiment.py).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import numpy as np

from jaxal.progress import STEPS  # at most one chunk per progress line (a tenth of the repetitions)

MIN_CHUNK = 2  # repetitions per chunk at least, unless experiment.max_batch asks for fewer
MAX_PADDING = 0.1  # share of padded (wasted) repetitions a chunking may add


def chunk_size(n: int, max_batch: int | None = None) -> int:
    """Repetitions per chunk for a batch of ``n``: ``max_batch`` when given; otherwise the most chunks (at most
    ``STEPS``, each of at least ``MIN_CHUNK``) whose padding stays within ``MAX_PADDING`` of n (n itself, one
    chunk, when none does: e.g. a prime n below 20)."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if max_batch is not None:
        return max(1, min(int(max_batch), n))
    for k in range(min(STEPS, n // MIN_CHUNK), 1, -1):
        size = -(-n // k)
        if k * size - n <= MAX_PADDING * n:
            return size
    return n


class Chunking(NamedTuple):
    """How ``n`` keys along ``axis`` are cut into chunks of ``size``.

    ``pad``: the last chunk is filled up with copies of the last key, so every chunk has one shape and compiles
    once (the copies' outputs are dropped); for independent calls (the batch's repetitions). Without it the last
    chunk is shorter: for a carry that must not take extra steps (forward RL's episodes).
    """

    n: int
    size: int
    axis: int = 0
    pad: bool = True

    def bounds(self) -> list[tuple[int, int]]:
        """(start, stop) of each chunk's real keys, in order."""
        return [(i, min(i + self.size, self.n)) for i in range(0, self.n, self.size)]

    def piece(self, keys, start: int, stop: int):
        """The keys of the chunk [start, stop): with ``pad``, ``size`` of them, copies of the last key after n."""
        lead = (slice(None),) * self.axis
        if not self.pad:
            return keys[lead + (slice(start, stop),)]
        return keys[lead + (np.minimum(np.arange(start, start + self.size), self.n - 1),)]

    def pieces(self, keys) -> list:
        """Every chunk's keys, in order."""
        return [self.piece(keys, start, stop) for start, stop in self.bounds()]


def compile_chunks(lower: Callable[[Any], Any], keys, chunking: Chunking) -> dict[int, Any]:
    """``lower(chunk_keys).compile()`` once per chunk length (the first chunk of each), by length: one entry
    with ``pad``, at most two without."""
    first: dict[int, tuple[int, int]] = {}
    for start, stop in chunking.bounds():
        length = chunking.size if chunking.pad else stop - start
        first.setdefault(length, (start, stop))
    return {length: lower(chunking.piece(keys, *first[length])).compile() for length in sorted(first)}


def run_chunks(step: Callable[[Any, Any], tuple[Any, Any]], keys, chunking: Chunking, carry: Any = None,
               after: Callable[[int, int, Any, Any], None] | None = None) -> tuple[Any, Any]:
    """``carry, out = step(carry, chunk_keys)`` for each chunk in order; each ``out`` is brought to the host
    (which waits for the chunk) and ``after(start, stop, carry, out)`` is called with the chunk's real keys
    [start, stop), its host outputs and the new carry. Returns the last carry and the outputs over the ``n`` keys
    (padding dropped), concatenated along ``axis`` as NumPy arrays."""
    parts = []
    lead = (slice(None),) * chunking.axis
    for start, stop in chunking.bounds():
        carry, out = step(carry, chunking.piece(keys, start, stop))
        out = jax.device_get(jax.block_until_ready(out))
        out = jax.tree.map(lambda a, n=stop - start: np.asarray(a)[lead + (slice(n),)], out)
        parts.append(out)
        if after is not None:
            after(start, stop, carry, out)
    return carry, jax.tree.map(lambda *a: np.concatenate(a, axis=chunking.axis), *parts)
