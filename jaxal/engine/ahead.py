"""Compile-ahead: batches compiled in background threads for runs that come later, held by an object its owner
creates and finishes (``jaxal.reproduce`` compiles the next part while the current one runs).

XLA compiles on one core and a run leaves the others partly idle, so the next part's compile overlaps the current
part's run. The compiled program depends on the settings and the shapes only (the domain's arrays are its
arguments), so a later ``compile_batch`` given this object, with equal settings and a domain built from them,
takes it, waiting for it if it is not ready; a failure in the background is left for that call to meet and report.
A background compile waits until the batch running in the foreground is compiled (``release``), so the two
compiles do not share the cores.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from jaxal.config import Hypers, Settings
from jaxal.domains.base import Domain
from jaxal.engine import batch
from jaxal.engine.plan import make_plan


def dyn_signature(dyn: Hypers) -> tuple:
    """The shapes and dtypes of the traced values: with the settings, what a compiled batch is specific to."""
    return tuple((np.shape(v), np.result_type(v).str) for v in jax.tree.leaves(dyn))


class CompileAhead:
    """Batches compiled ahead of their run, by (settings, ``dyn_signature``), owned by the caller that runs them.

    ``start`` begins a background compile, ``take`` (called by ``compile_batch``) hands one over, ``release``
    lets pending compiles begin, ``finish`` waits for every thread and drops what no run took.
    """

    def __init__(self) -> None:
        self._entries: dict[tuple, dict[str, Any]] = {}
        self._lock = threading.Lock()
        # Set once the batch running in the foreground is compiled (``compile_batch``) or has given up (the
        # owner's ``release``): a compile ahead waits for it.
        self._foreground_compiled = threading.Event()

    def start(self, build: Callable[[], Domain], s: Settings, dyn: Hypers) -> None:
        """Build the domain (``build()``) and compile the batch ``run_batch`` will run for ``s``, in a background
        thread, once the foreground batch is compiled. JAX's backends must be started (and
        ``experiment.devices`` set) before this is called."""
        key = (s, dyn_signature(dyn))
        done = threading.Event()
        entry: dict[str, Any] = {"done": done, "compiled": None}
        self._foreground_compiled.clear()

        def work():
            try:
                self._foreground_compiled.wait()
                domain = build()
                plan = make_plan(s)
                entry["compiled"] = batch.compile_plan(domain, s, plan, *batch.placed(plan, domain.params, dyn))
            except Exception:  # noqa: BLE001 - run_batch compiles again and reports the error itself
                entry["compiled"] = None
            finally:
                done.set()

        # Not a daemon: the interpreter must not exit while XLA compiles (that aborts the process); ``finish``
        # waits for it.
        entry["thread"] = threading.Thread(target=work, name="jaxal-compile-ahead")
        with self._lock:
            self._entries[key] = entry
        entry["thread"].start()

    def take(self, s: Settings, dyn: Hypers):
        """The program compiled ahead for ``s`` and these traced values' shapes (waiting for it), or None: none was
        started, or its compile failed."""
        with self._lock:
            entry = self._entries.pop((s, dyn_signature(dyn)), None)
        if entry is None:
            return None
        entry["done"].wait()
        return entry["compiled"]

    def release(self) -> None:
        """Let a pending compile start: the foreground batch is compiled, or will not be (its run failed
        before). ``compile_batch`` calls it after its compile."""
        self._foreground_compiled.set()

    def finish(self) -> None:
        """Release and wait for every pending compile, and drop what no run took."""
        self.release()
        with self._lock:
            entries = list(self._entries.values())
            self._entries.clear()
        for entry in entries:
            entry["thread"].join()
