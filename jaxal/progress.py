"""The progress log of a long batch: finished repetitions are counted as each chunk ends, and a line is logged at
each tenth with the time left.

The chunks themselves are cut and run by ``jaxal.engine.chunks``; the batch owns one ``Progress`` per run and
reports every finished chunk to it.
"""

from __future__ import annotations

import logging
import threading
import time

log = logging.getLogger(__name__)
STEPS = 10  # at most this many progress lines per batch (each tenth of the repetitions)


class Progress:
    """Counts finished repetitions of a batch of ``total`` and logs at each tenth, with the time left."""

    def __init__(self, total: int) -> None:
        self._lock = threading.Lock()
        self.total, self.done, self.step, self.t0 = total, 0, 0, time.perf_counter()

    def add(self, n: int) -> None:
        """``n`` more repetitions are done."""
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
