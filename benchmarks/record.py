"""What a run records beside its rows: the machine it ran on (latest.json's ``machine``, from ``jaxal.machine``, the
probe results.json and REPORT.md use too) and latest.md, the rows as one table with the machine on top."""

from __future__ import annotations

import os
import platform
import time

import jax
import numpy as np

from benchmarks.harness import fmt
from benchmarks.plans import Plan
from benchmarks.process import BLAS_VARS, NUMPY_FIRST, REPO_DIR
from jaxal import experiment, machine


def machine_info() -> dict:
    cpu = machine.cpu()
    commit, dirty = machine.git_revision(REPO_DIR, short=True)
    return {
        "cpu": cpu.model or "unknown",
        "cpu_cache": cpu.cache,
        "simd": [f for f in ("avx512f", "avx2", "fma") if f in cpu.flags],
        "logical_cpus": os.cpu_count(),
        "physical_cores": cpu.physical_cores,
        "usable_cpus": experiment.usable_cores(),
        "jax": jax.__version__,
        "jaxlib": machine.dist_version("jaxlib"),
        "devices": machine.devices()["devices"],
        "numpy": np.__version__,
        "python": platform.python_version(),
        "blas_threads": {k: os.environ.get(k) for k in BLAS_VARS},
        "blas_pinned_before_numpy": not NUMPY_FIRST,
        "persistent_cache_in_process": jax.config.jax_compilation_cache_dir,
        "loadavg_start": list(os.getloadavg()),
        "git_commit": commit or "",
        "git_dirty": dirty,
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
    }


def markdown(machine: dict, rows: list[dict], plan: Plan, total_s: float) -> str:
    m = machine
    head = [
        f"# jaxal bench ({plan.name})",
        "",
        f"- machine: {m['cpu']} ({m['physical_cores']} cores, {m['logical_cpus']} logical, cache {m['cpu_cache']}, "
        f"{'/'.join(m['simd'])}); jax {m['jax']} (jaxlib {m['jaxlib']}), devices {', '.join(m['devices'])}",
        f"- numpy {m['numpy']}, python {m['python']}; NumPy BLAS threads "
        f"{m['blas_threads'].get('OPENBLAS_NUM_THREADS')} (pinned before NumPy: {m['blas_pinned_before_numpy']}); "
        f"git {m['git_commit']}{' (dirty)' if m['git_dirty'] else ''}; {m['date']}",
        f"- load average (1, 5, 15 min): start {', '.join(f'{v:.2f}' for v in m['loadavg_start'])}, end "
        f"{', '.join(f'{v:.2f}' for v in m['loadavg_end'])}; bench wall time {total_s:.0f} s",
        "- medians of `runs` timed runs after one warm-up call each, the two sides alternating; ratio = their "
        "seconds / ours (> 1: jaxal faster); floor_* rows: ratio = achieved / floor (>= 1)",
        "",
        "| id | seconds | vs | vs seconds | ratio | runs |",
        "|---|---|---|---|---|---|",
    ]
    body = [f"| {r['id']} | {fmt(r['seconds'])} | {r['vs'] or ''} | {fmt(r['vs_seconds'])} | {fmt(r['ratio'])} "
            f"| {fmt(r.get('runs'))} |" for r in rows]
    notes = ["", "Notes:", ""] + [f"- **{r['id']}**: " + ". ".join(x for x in (r["what"], r["note"]) if x)
                                  for r in rows]
    return "\n".join(head + body + notes) + "\n"
