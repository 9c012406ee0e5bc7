"""``python -m benchmarks.bench`` (``make bench``): the command line, and one run of the chosen groups into latest.json,
latest.md and scaling.png (docs/bench.md)."""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time
from collections.abc import Callable

import jax

from benchmarks import plots, record
from benchmarks.groups import cold, converged, coupling, floors, grid, lscde, mce, peers, reirl, scaling, table3, vi
from benchmarks.harness import Bench, log
from benchmarks.plans import FULL, GROUPS, QUICK, TINY, Plan
from jaxal import report

DESCRIPTION = ("``make bench`` = ``python -m benchmarks.bench``: jaxal against a Python loop, NumPy and pymdptoolbox, "
               "in ONE run.")


def _grid(b: Bench) -> None:
    grid.bench_grid(b)
    grid.bench_progress(b)


# Each group's rows but the cold run's, which takes the compilation cache the run shares with it; the scaling group
# returns its figure's data.
GROUP_RUNS: dict[str, Callable[[Bench], object]] = {
    "grid": _grid, "table3": table3.bench_table3, "vi": vi.bench_vi, "lscde": lscde.bench_lscde,
    "coupling": coupling.bench_coupling, "reirl": reirl.bench_reirl, "mce": mce.bench_mce, "peers": peers.bench_peers,
    "scaling": scaling.bench_scaling, "converged": converged.bench_converged,
}


def run(plan: Plan, out_dir: str, groups: tuple = GROUPS) -> dict:
    t_start = time.perf_counter()
    machine = record.machine_info()
    b = Bench(plan)
    b.groups = groups
    log(f"plan {plan.name}; groups {', '.join(groups)}; load average {machine['loadavg_start']}")
    cache_tmp = None
    order = GROUPS
    if plan.share_cache and "cold" in groups:
        # Tiny: the cold CLI run compiles first, and this process reuses its persistent compilation cache.
        cache_tmp = tempfile.TemporaryDirectory(prefix="jaxal-bench-cache-")
        jax.config.update("jax_compilation_cache_dir", cache_tmp.name)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        order = ("cold",) + tuple(g for g in GROUPS if g != "cold")
    rates = floors.machine_rates(b)
    scaling_data = None
    for group in order:
        if group not in groups:
            continue
        t0 = time.perf_counter()
        log(f"--- {group}")
        if group == "cold":
            cold.bench_cold(b, cache_tmp.name if cache_tmp is not None else None)
        else:
            out = GROUP_RUNS[group](b)
            if group == "scaling":
                scaling_data = out
        log(f"--- {group} took {time.perf_counter() - t0:.1f} s; load average {os.getloadavg()[0]:.2f}")
    floors.bench_floors(b, rates)
    if cache_tmp is not None:
        cache_tmp.cleanup()
    machine["loadavg_end"] = list(os.getloadavg())
    total_s = time.perf_counter() - t_start
    machine["bench_wall_s"] = total_s
    rows = b.rows
    result = {"machine": machine, "plan": dataclasses.asdict(plan), "rows": rows}
    os.makedirs(out_dir, exist_ok=True)
    report.write_json(os.path.join(out_dir, "latest.json"), result)
    md = record.markdown(machine, rows, plan, total_s)
    report.atomic_write(os.path.join(out_dir, "latest.md"), md)
    if scaling_data is not None:
        plots.plot_scaling(scaling_data, os.path.join(out_dir, "scaling.png"))
    print(md, flush=True)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench", description=DESCRIPTION)
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="fewer repetitions and runs (a smoke check)")
    mode.add_argument("--tiny", action="store_true", help="tiny loops and counts (the test); numbers mean nothing")
    parser.add_argument("--out", default="bench", help="output folder (default bench/ under the current directory)")
    parser.add_argument("--only", default=None, help=f"comma-separated groups among {', '.join(GROUPS)}")
    parser.add_argument("--runs", type=int, default=None, help="timed runs per row (default: the plan's)")
    parser.add_argument("--budget", type=float, default=None,
                        help="skip a scaling point whose one run is predicted to take longer than this many seconds "
                             "(default 300; 0: run every point)")
    args = parser.parse_args(argv)
    plan = TINY if args.tiny else QUICK if args.quick else FULL
    if args.runs is not None:
        plan = dataclasses.replace(plan, runs=max(1, args.runs))
    if args.budget is not None:
        plan = dataclasses.replace(plan, budget_s=max(0.0, args.budget))
    groups = GROUPS
    if args.only:
        groups = tuple(g.strip() for g in args.only.split(",") if g.strip())
        unknown = [g for g in groups if g not in GROUPS]
        if unknown:
            parser.error(f"--only: unknown group(s) {', '.join(unknown)}; allowed: {', '.join(GROUPS)}")
    run(plan, args.out, groups)
    return 0
