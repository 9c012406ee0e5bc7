"""Progress of the long batch: the repetitions run in equal chunks, one call of the compiled batch each, and
every finished chunk is logged with the repetitions done and the time left.

The chunks are driven from the host (``run_in_chunks``) rather than by a host callback inside the compiled
program, because JAX's persistent compilation cache does not store programs that hold host callbacks: a logged
scan over chunks recompiled every run. Every chunk has the same size (the keys are padded with copies of the last
one, whose outputs are dropped), so the batch compiles once. ``chunk_size`` picks about a tenth of the
repetitions a chunk, never fewer than 2 unless ``experiment.max_batch`` asks for fewer (a call's overhead is then
shared). Under ``experiment.repetitions=loop`` the chunking changes no number (tests/test_experiment.py).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import jax
import numpy as np

log = logging.getLogger(__name__)
STEPS = 10  # at most about this many progress lines per batch (each tenth of the repetitions)
MIN_CHUNK = 2  # repetitions per chunk at least, unless experiment.max_batch asks for fewer
MAX_PADDING = 0.1  # share of padded (wasted) repetitions a chunking may add


class Progress:
    """Counts finished repetitions and logs at each tenth, with the time left."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.start(0)

    def start(self, total: int) -> None:
        """A new batch of ``total`` repetitions begins now."""
        with self._lock:
            self.total, self.done, self.step, self.t0 = total, 0, 0, time.perf_counter()

    def add(self, n: int) -> None:
        with self._lock:
            self.done += n
            if self.total <= 0:
                return
            step = min(STEPS, self.done * STEPS // self.total)
            if step <= self.step:
                return
            self.step = step
            elapsed = time.perf_counter() - self.t0
            left = elapsed * (self.total - self.done) / self.done
            log.info(f"repetitions {self.done}/{self.total} done in {elapsed:.1f} s; about {left:.0f} s left")


PROGRESS = Progress()  # run_batch starts it before each batch; run_in_chunks reports each chunk here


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


def pad_keys(keys, size: int) -> list:
    """``keys`` [n, ...] in chunks of ``size``, the last padded with copies of the last key."""
    n = keys.shape[0]
    n_chunks = -(-n // size)
    idx = np.minimum(np.arange(n_chunks * size), n - 1).reshape(n_chunks, size)
    return [keys[row] for row in idx]


def run_in_chunks(call: Callable, keys, size: int):
    """``call(chunk_keys)`` for each chunk of ``size`` keys (the last padded with copies of the last key), in
    order; each chunk's outputs are brought to the host and counted in ``PROGRESS``. Returns the outputs over the
    ``n`` keys (the padding dropped), concatenated along the leading axis as NumPy arrays."""
    n = keys.shape[0]
    parts = []
    for i, chunk in enumerate(pad_keys(keys, size)):
        parts.append(jax.device_get(jax.block_until_ready(call(chunk))))
        PROGRESS.add(min(size, n - i * size))
    return jax.tree.map(lambda *a: np.concatenate(a)[:n], *parts)
