"""``grid_cold_s``: the command line ``python -m jaxal domain=grid3d2d`` in a fresh process, start to exit."""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time

from benchmarks.harness import Bench
from benchmarks.problems import grid_cfg, hydra_overrides
from benchmarks.process import REPO_DIR, subprocess_env


def bench_cold(b: Bench, cache: str | None = None) -> None:
    """``python -m jaxal domain=grid3d2d`` in a fresh process, start to exit, as a user waits for it.

    Its persistent compilation cache (``JAXAL_CACHE_DIR``) is ``cache`` (empty when given) or a temporary folder.
    """
    plan = b.plan
    overrides = hydra_overrides(grid_cfg(plan)) if plan.name == "tiny" else []
    if plan.name != "tiny" and plan.methods is not None:
        overrides = [f"experiment.methods={json.dumps(list(plan.methods))}"]
    env = subprocess_env()
    env["HYDRA_FULL_ERROR"] = "1"
    with tempfile.TemporaryDirectory(prefix="jaxal-bench-") as tmp:
        if cache is None:
            cache = os.path.join(tmp, "jax_cache")
        os.makedirs(cache, exist_ok=True)
        env["JAXAL_CACHE_DIR"] = cache
        results = []
        for i in range(plan.cold_runs):
            run_dir = os.path.join(tmp, f"run{i}")
            cmd = [sys.executable, "-m", "jaxal", "domain=grid3d2d", *overrides, f"hydra.run.dir={run_dir}"]
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, cwd=REPO_DIR, env=env, capture_output=True, text=True, timeout=1800)
            wall = time.perf_counter() - t0
            if proc.returncode != 0:
                raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}:\n{proc.stderr[-2000:]}")
            timing = {}
            with contextlib.suppress(OSError, ValueError):
                with open(os.path.join(run_dir, "results.json")) as fh:
                    timing = json.load(fh).get("timing", {})
            n_cache = sum(len(files) for _, _, files in os.walk(cache))
            results.append((wall, timing, n_cache))
    wall, timing, n_cache = results[0]
    cache_on = n_cache > 0
    parts = ", ".join(f"{k} {v:.1f} s" for k, v in timing.items() if isinstance(v, int | float))
    cmd_txt = "python -m jaxal domain=grid3d2d" + (" " + " ".join(overrides) if overrides else "")
    b.add("grid_cold_s", wall, runs=1, what=f"`{cmd_txt}` in a fresh process, start to exit (figures included)",
          note=f"persistent compilation cache {'on' if cache_on else 'off'} (JAXAL_CACHE_DIR=<empty temp dir>; "
               f"{n_cache} entries written); inside: {parts}", timing=timing, cache_entries=n_cache)
    if len(results) > 1:
        wall2, timing2, _ = results[1]
        parts2 = ", ".join(f"{k} {v:.1f} s" for k, v in timing2.items() if isinstance(v, int | float))
        b.add("grid_cold_cached_s", wall2, runs=1, what="the same command again, a fresh process",
              note=f"persistent cache from the first run {'(on)' if cache_on else '(off: nothing was written)'}; "
                   f"inside: {parts2}", timing=timing2)
