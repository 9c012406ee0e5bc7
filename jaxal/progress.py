"""Progress of the long batch: ``lax.map`` in chunks of repetitions that reports each finished chunk to the host.

``experiment.max_batch`` already runs the repetitions as a scan over vmapped chunks (``jax.lax.map`` with
``batch_size``); ``chunked_map`` is that same computation (the same chunks, then the remainder) with a
``jax.debug.callback`` after each chunk, so a run of minutes logs how many repetitions are done and about how long
the rest will take. The callback reads one element of the chunk's output (so it fires once the chunk is computed)
and changes no number.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import jax

log = logging.getLogger(__name__)
STEPS = 10  # at most about this many progress lines per batch (each tenth of the repetitions)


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


def _report(n: int, probe) -> None:
    del probe  # only orders the callback after the chunk's computation
    PROGRESS.add(n)


def chunked_map(f: Callable, keys, batch_size: int):
    """``jax.lax.map(f, keys, batch_size=batch_size)``, telling ``PROGRESS`` after each chunk."""
    n = keys.shape[0]
    n_chunks, remainder = divmod(n, batch_size)
    body = jax.vmap(f)

    def chunk(ks, size: int):
        out = body(ks)
        probe = next((leaf.reshape(-1)[0] for leaf in jax.tree.leaves(out) if leaf.size), size)
        jax.debug.callback(_report, size, probe)
        return out

    parts = []
    if n_chunks:
        head = keys[: n_chunks * batch_size].reshape((n_chunks, batch_size) + keys.shape[1:])
        _, ys = jax.lax.scan(lambda carry, ks: (carry, chunk(ks, batch_size)), (), head)
        parts.append(jax.tree.map(lambda y: y.reshape((n_chunks * batch_size,) + y.shape[2:]), ys))
    if remainder:
        parts.append(chunk(keys[n_chunks * batch_size:], remainder))
    if len(parts) == 1:
        return parts[0]
    return jax.tree.map(lambda a, b: jax.numpy.concatenate([a, b]), *parts)

