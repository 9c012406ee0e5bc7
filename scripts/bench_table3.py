"""Table III as ONE batch against a Python loop over its sweep points, each point its own batch.

    .venv/bin/python scripts/bench_table3.py [--out DIR] [--repeats N] [hydra overrides ...]

Both paths call ``experiment.run_batch`` with the same settings and repetition keys; the loop gives it a sweep of
one value at a time (no padding: n_max = n_c, b = min(n_kernels, n_c)). Because the samples are nested and the keys
shared, the loop's numbers are the batch's numbers, repetition by repetition, up to float32 rounding; the script
checks that too. Compile and run seconds are measured apart; with ``--repeats N`` the batch and the loop
alternate N times and each time is the minimum (for a shared machine). Writes ``bench_table3.json`` and
``bench_table3.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from jaxal import cli, config, experiment, report, runner
from jaxal.domains import grid3d2d

METRIC = "policy_loss_1e-2"


def settings_from(overrides: list[str]) -> config.Settings:
    with initialize_config_dir(config_dir=cli.CONFIG_DIR, version_base="1.3"):
        cfg = compose("config", overrides=["domain=grid3d2d", "experiment=table3", *overrides])
    return config.load(OmegaConf.to_container(cfg, resolve=True))


def one_point(s: config.Settings, n: int) -> config.Settings:
    sweep = dataclasses.replace(s.experiment.sweep, n_paired=(n,))
    return dataclasses.replace(s, experiment=dataclasses.replace(s.experiment, sweep=sweep))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="outputs/bench_table3", help="output folder")
    parser.add_argument("--repeats", type=int, default=1, help="alternate batch and loop this many times")
    args, overrides = parser.parse_known_args(argv)
    s = settings_from(overrides)
    sweep = experiment.sweep_values(s)
    t = time.perf_counter()
    domain = grid3d2d.build(s)
    build_s = time.perf_counter() - t
    dyn = config.dynamic(s)

    # The machine may be shared: batch and loop alternate, and each time is the minimum over the repeats.
    batches, loops = [], []
    for rep in range(args.repeats):
        batch = experiment.run_batch(domain, s, dyn)
        runner.stage(f"[{rep + 1}/{args.repeats}] one batch {batch.batch_shape}: compile {batch.compile_s:.2f} s, "
                     f"run {batch.run_s:.2f} s")
        batches.append(batch)
        loop = []
        for n in sweep:
            res = experiment.run_batch(domain, one_point(s, n), dyn)
            runner.stage(f"[{rep + 1}/{args.repeats}] loop point n_paired={n} {res.batch_shape}: "
                         f"compile {res.compile_s:.2f} s, run {res.run_s:.2f} s")
            loop.append(res)
        loops.append(loop)
    batch, loop = batches[0], loops[0]

    b_loss = batch.metrics[METRIC][0, 0]  # [n_sweep, R]
    l_loss = np.stack([r.metrics[METRIC][0, 0, 0] for r in loop])
    same_cv = np.stack([np.stack([batch.fit[k][i] == r.fit[k][0] for i, r in enumerate(loop)])
                        for k in ("sigma", "lambda")])  # [2, n_sweep, R]
    rows = []
    for i, n in enumerate(sweep):
        bm, bsd, _ = report.summarise(b_loss[i])
        lm, lsd, _ = report.summarise(l_loss[i])
        rows.append({"n_paired": n, "batch_mean": bm, "batch_sd": bsd, "loop_mean": lm, "loop_sd": lsd,
                     "max_abs_diff": float(np.max(np.abs(b_loss[i] - l_loss[i]))),
                     "reps_same_sigma_lambda": int(np.sum(np.all(same_cv[:, i], axis=0)))})
    b_compile, b_run = min(b.compile_s for b in batches), min(b.run_s for b in batches)
    p_compile = [min(lp[i].compile_s for lp in loops) for i in range(len(sweep))]
    p_run = [min(lp[i].run_s for lp in loops) for i in range(len(sweep))]
    timing = {
        "build_s": build_s,
        "repeats": args.repeats,
        "statistic": "minimum over repeats",
        "batch": {"compile_s": b_compile, "run_s": b_run, "total_s": b_compile + b_run,
                  "all_run_s": [b.run_s for b in batches]},
        "loop": {"compile_s": sum(p_compile), "run_s": sum(p_run), "total_s": sum(p_compile) + sum(p_run),
                 "all_run_s": [sum(r.run_s for r in lp) for lp in loops],
                 "per_point": [{"n_paired": n, "compile_s": c, "run_s": r}
                               for n, c, r in zip(sweep, p_compile, p_run, strict=True)]},
    }
    out = {"batch_shape": list(batch.batch_shape), "loop_batch_shapes": [list(r.batch_shape) for r in loop],
           "n_reps": s.experiment.n_reps, "sweep": list(sweep), "overrides": overrides, "rows": rows,
           "timing": timing, "environment": runner.environment()}
    b, lp = timing["batch"], timing["loop"]
    md = [
        f"**Table III: one batch {tuple(batch.batch_shape)} vs a loop over {len(sweep)} sweep points** "
        f"({s.experiment.n_reps} repetitions, {out['environment']['device']}, {out['environment']['cpu_count']} "
        f"CPUs, minimum of {args.repeats} alternating repeats)",
        "",
        "| | compile [s] | run [s] | total [s] |",
        "|---|---|---|---|",
        f"| one batch | {b['compile_s']:.1f} | {b['run_s']:.1f} | {b['total_s']:.1f} |",
        f"| loop of {len(sweep)} batches | {lp['compile_s']:.1f} | {lp['run_s']:.1f} | {lp['total_s']:.1f} |",
        "",
        "| n_paired | batch mean | batch sd | loop mean | loop sd | max abs diff | reps with same (sigma, lambda) |",
        "|---|---|---|---|---|---|---|",
        *(f"| {r['n_paired']} | {r['batch_mean']:.2f} | {r['batch_sd']:.2f} | {r['loop_mean']:.2f} | "
          f"{r['loop_sd']:.2f} | {r['max_abs_diff']:.2g} | {r['reps_same_sigma_lambda']} |" for r in rows),
    ]
    os.makedirs(args.out, exist_ok=True)
    report.write_json(os.path.join(args.out, "bench_table3.json"), out)
    report.atomic_write(os.path.join(args.out, "bench_table3.md"), "\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
