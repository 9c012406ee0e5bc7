"""Table III's sweep over n_paired as one batch against a loop over its points, run and compile."""

from __future__ import annotations

import dataclasses
import os

from benchmarks.harness import Bench, alternate, med
from benchmarks.problems import build_grid, compile_batch, grid_settings
from jaxal.paths import CONFIG_DIR


def bench_table3(b: Bench) -> None:
    plan = b.plan
    if plan.table3_sweep is None:
        b.skip("table3_batch_vs_loop", f"--{plan.name}")
        b.skip("table3_compile_vs_loop", f"--{plan.name}")
        return
    sweep = list(plan.table3_sweep)
    from omegaconf import OmegaConf

    table3 = OmegaConf.load(os.path.join(CONFIG_DIR, "experiment", "table3.yaml"))  # as `experiment=table3`
    s = grid_settings(plan, plan.table3_reps, **{"domain.goals": [[12, 12, 12]], "experiment.methods": ["Proposed"],
                                                 "experiment.sweep": {"n_paired": sweep},
                                                 "reirl.ladder_chunk": int(table3.reirl.ladder_chunk)})
    dom, _ = build_grid(s)
    run_batch, compile_s = compile_batch(dom, s, plan.table3_reps)
    points, compile_loop = [], 0.0
    for n in sweep:
        sn = dataclasses.replace(s, experiment=dataclasses.replace(
            s.experiment, sweep=dataclasses.replace(s.experiment.sweep, n_paired=(n,))))
        fn, c = compile_batch(dom, sn, plan.table3_reps)
        points.append(fn)
        compile_loop += c

    def loop():
        return [fn() for fn in points]

    t = alternate({"batch": run_batch, "loop": loop}, plan.runs)
    what = (f"Table III: goal (12,12,12), Proposed, n_paired {sweep} x {plan.table3_reps} repetitions as ONE batch "
            "(padded to 200 and masked)")
    b.add("table3_batch_vs_loop", med(t["batch"]), f"loop over the {len(sweep)} points, each its own batch",
          med(t["loop"]), runs=plan.runs, what=what, note="run only")
    b.add("table3_compile_vs_loop", compile_s, f"the {len(sweep)} per-point compiles", compile_loop, runs=1,
          what="Table III compile: one batch vs one compile per sweep point", note="each compiled once")
