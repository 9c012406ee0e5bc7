"""Progress of the long batch: the repetitions run as a scan over equal chunks, each reported to the host when done.

``chunked_map`` vmaps ``f`` over a chunk of repetition keys and scans over the chunks (``jax.lax.map`` with
``batch_size``, but with a ``jax.debug.callback`` after each chunk), so a run of minutes logs how many repetitions
are done and about how long the rest will take. The callback reads one element of the chunk's output (so it fires
once the chunk is computed) and changes no number.

Every chunk has the same size: the keys are padded with copies of the last one, whose outputs are dropped, so the
body is compiled once (``lax.map``'s remainder would compile a second one). ``chunk_size`` picks about a tenth of
the repetitions a chunk, never fewer than 2 (a vmap over one key is a different program for XLA, whose float32
rounding differs from a batch's; batches of 2 or more give the numbers of the whole batch, tests/test_progress.py).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp

log = logging.getLogger(__name__)
STEPS = 10  # at most about this many progress lines per batch (each tenth of the repetitions)
MIN_CHUNK = 2  # repetitions per chunk at least, unless experiment.max_batch asks for fewer
MAX_PADDING = 0.1  # share of padded (wasted) repetitions a chunking may add


class Progress:
    """Counts finished repetitions (from every device's chunks) and logs at each tenth, with the time left."""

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


PROGRESS = Progress()  # the batch's callbacks report here; run_batch starts it before each batch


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


def chunked_map(f: Callable, keys, batch_size: int, report: bool = True):
    """``vmap(f)`` over ``keys`` [n, ...] in chunks of ``batch_size`` (a scan; the last chunk padded with copies
    of the last key, their outputs dropped), telling ``PROGRESS`` after each chunk when ``report``."""
    n = keys.shape[0]
    n_chunks = -(-n // batch_size)
    body = jax.vmap(f)
    if n_chunks == 1 and batch_size == n:
        return body(keys)
    padded = jnp.concatenate([keys, jnp.repeat(keys[-1:], n_chunks * batch_size - n, axis=0)])
    head = padded.reshape((n_chunks, batch_size) + keys.shape[1:])

    def chunk(i, ks):
        out = body(ks)
        if report:
            probe = next((leaf.reshape(-1)[0] for leaf in jax.tree.leaves(out) if leaf.size), i)
            jax.debug.callback(_report, jnp.minimum(batch_size, n - i * batch_size), probe)
        return i + 1, out

    _, ys = jax.lax.scan(chunk, jnp.int32(0), head)
    return jax.tree.map(lambda y: y.reshape((n_chunks * batch_size,) + y.shape[2:])[:n], ys)


def _report(n, probe) -> None:
    del probe  # only orders the callback after the chunk's computation
    PROGRESS.add(int(n))
