"""The timing harness: zero-argument functions timed alternately after a warm-up, their medians, and the rows
they become (``Bench``: the keys of latest.json's rows, ``ROW_KEYS``)."""

from __future__ import annotations

import statistics
import sys
import time
from collections.abc import Callable

import jax

from benchmarks.plans import GROUPS, Plan

ROW_KEYS = ("id", "seconds", "vs", "vs_seconds", "ratio")
# The rows every full run has (tests/test_bench.py checks them in the tiny run).
REQUIRED_IDS = ("grid_batch_vs_loop", "grid_batch_vs_numpy", "grid_cold_s", "vi20_s", "lscde20_vs_numpy",
                "reirl_vs_numpy", "floor_grid_batch", "floor_lscde20", "floor_reirl")


def log(msg: str) -> None:
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


def _wait(out) -> None:
    if out is not None:
        jax.block_until_ready(out)


def time_call(fn: Callable) -> float:
    t0 = time.perf_counter()
    _wait(fn())
    return time.perf_counter() - t0


def alternate(fns: dict[str, Callable], runs: int, warmup: bool | tuple = True) -> dict[str, list[float]]:
    """Time each zero-argument function ``runs`` times, alternating between them, after one warm-up call each
    (``warmup``: all, none, or the names to warm up, when the others were warmed up already)."""
    warm = tuple(fns) if warmup is True else () if warmup is False else warmup
    for name in warm:
        _wait(fns[name]())
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(runs):
        for name, fn in fns.items():
            times[name].append(time_call(fn))
    return times


def med(xs) -> float:
    return float(statistics.median(xs))


def fmt(x, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float | int):
        return f"{x:.{digits}g}"
    return str(x)


class Bench:
    """Collects rows (the 5 keys of the JSON schema plus runs, a short label and a note)."""

    def __init__(self, plan: Plan):
        self.plan = plan
        self.rows: list[dict] = []
        self.shared: dict = {}  # results later rows reuse (compiled batches, counts, medians)
        self.groups: tuple = GROUPS

    def add(self, id_: str, seconds, vs=None, vs_seconds=None, ratio=None, *, what: str = "", note: str = "",
            runs=None, **extra) -> dict:
        if ratio is None and seconds is not None and vs_seconds is not None and seconds > 0:
            ratio = vs_seconds / seconds
        row = {"id": id_, "seconds": seconds, "vs": vs, "vs_seconds": vs_seconds, "ratio": ratio, "runs": runs,
               "what": what, "note": note, **extra}
        self.rows.append(row)
        shown = "" if ratio is None else f" ratio {ratio:.3g}"
        log(f"{id_}: {fmt(seconds)} s" + ("" if vs_seconds is None else f" vs {fmt(vs_seconds)} s") + shown)
        return row

    def skip(self, id_: str, why: str, what: str = "") -> None:
        self.add(id_, None, what=what, note=f"skipped: {why}", runs=0)
