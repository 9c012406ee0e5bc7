"""Stopping rules: the converged defaults against the fixed counts (grid, link arms), and ``make reproduce`` end to
end, cold and warm."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import tempfile
import time

import jax
import numpy as np

from benchmarks.harness import Bench, alternate, med
from benchmarks.plans import GRID_METHODS, Plan
from benchmarks.problems import compile_batch, grid_settings
from benchmarks.process import REPO_DIR, subprocess_env
from jaxal import config
from jaxal.core import reirl
from jaxal.domains import grid3d2d
from jaxal.paths import CONFIG_DIR

# The fixed-count algorithm: plain proximal gradient for all reirl.n_iters iterations, value iteration for all
# vi.n_sweeps sweeps (a tolerance only an exact fixed point meets).
FIXED_COUNTS = {"reirl.accelerate": False, "reirl.until_converged": False, "vi.tol": 1e-30}
FIXED_LAYOUT = "fold"  # REIRL's batch layout of the fixed counts (the defaults run each instance in its own loop)


def _counts(out: dict) -> dict:
    it, why = np.asarray(out["reirl_iters"]).ravel(), np.asarray(out["reirl_stop_reason"]).ravel()
    return {"reirl_iters_median": float(np.median(it)), "reirl_iters_max": int(it.max()),
            "reirl_stop_reasons": {n: int(np.sum(why == i)) for i, n in enumerate(reirl.STOP_REASONS)},
            "vi_sweeps_median": float(np.median(np.asarray(out["vi_sweeps"])))}


def _converged_vs_fixed(b: Bench, id_: str, s: config.Settings, build, n_reps: int, what: str) -> None:
    """The batch with the configured stopping rules against the fixed counts: compiled apart, timed alternately."""
    fixed = dataclasses.replace(s, reirl=dataclasses.replace(s.reirl, accelerate=False, until_converged=False,
                                                             batch_layout=FIXED_LAYOUT),
                                vi=dataclasses.replace(s.vi, tol=FIXED_COUNTS["vi.tol"]))
    dom, dom_fixed = build(s), build(fixed)  # a domain's evaluation reads vi.* when it is built
    jax.block_until_ready((dom.params, dom_fixed.params))
    run_new, compile_new = compile_batch(dom, s, n_reps)
    # The fixed counts as they ran before the stopping rules: every instance for all n_iters, so a repetition's
    # instances folded into one loop (one [B, K] x [K, N] product per step) waste nothing and that layout is theirs.
    run_fixed, compile_fixed = compile_batch(dom_fixed, fixed, n_reps)
    t = alternate({"new": run_new, "fixed": run_fixed}, max(1, b.plan.runs // 2))
    counts = _counts(run_new()[0])
    fixed_counts = _counts(run_fixed()[0])
    b.add(id_, med(t["new"]), f"the fixed counts: plain proximal gradient x {s.reirl.n_iters}, value iteration x "
          f"{s.vi.n_sweeps}, instances folded", med(t["fixed"]), runs=len(t["new"]), what=what,
          note=f"REIRL iterations median {counts['reirl_iters_median']:g} (max {counts['reirl_iters_max']}), stopped "
               f"by {counts['reirl_stop_reasons']}; value-iteration sweeps median {counts['vi_sweeps_median']:g} "
               f"(fixed: {fixed_counts['vi_sweeps_median']:g}); compile {compile_new:.1f} s vs {compile_fixed:.1f} s; "
               f"load average {os.getloadavg()[0]:.1f}",
          counts=counts, fixed_counts=fixed_counts, compile_s=compile_new, fixed_compile_s=compile_fixed)


def _linkarms_settings(plan: Plan) -> config.Settings:
    from omegaconf import OmegaConf

    arms = OmegaConf.to_container(OmegaConf.load(os.path.join(CONFIG_DIR, "domain", "linkarms.yaml")))
    # The five methods of the grid rows: the stopping rules change REIRL and value iteration, and the per-dimension
    # search (the same on both sides of the ratio) has its own rows (lscde20_per_dim).
    cfg = {"domain": arms["domain"], "reirl": arms.get("reirl", {}),
           "experiment": {"figures": False, "n_reps": plan.n_reps, "methods": list(GRID_METHODS)}}
    if plan.name == "tiny":
        cfg["reirl"].update(n_samples=100, n_iters=40)
        cfg["vi"] = {"n_sweeps": 100}
        cfg["experiment"]["methods"] = ["Random"]
    return config.load(cfg)


def _reproduce(b: Bench) -> None:
    """``python -m jaxal.reproduce`` end to end in fresh processes: cold (an empty compilation cache), then warm."""
    env = subprocess_env()
    quick = ["--quick"] if b.plan.name != "full" else []
    with tempfile.TemporaryDirectory(prefix="jaxal-bench-reproduce-") as tmp:
        env["JAXAL_CACHE_DIR"] = os.path.join(tmp, "jax_cache")
        os.makedirs(env["JAXAL_CACHE_DIR"])
        for id_, label in (("reproduce_cold_s", "an empty compilation cache"),
                           ("reproduce_warm_s", "the cache the cold run wrote")):
            cmd = [sys.executable, "-m", "jaxal.reproduce", *quick, "--out", os.path.join(tmp, "out")]
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, cwd=REPO_DIR, env=env, capture_output=True, text=True, timeout=3600)
            wall = time.perf_counter() - t0
            if proc.returncode != 0:
                raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}:\n{proc.stderr[-2000:]}")
            b.add(id_, wall, runs=1, what=f"`python -m jaxal.reproduce{' --quick' if quick else ''}` (every part) in a "
                  f"fresh process with {label}", note=f"load average {load:.1f} at the start")


def bench_converged(b: Bench) -> None:
    """Rows ``grid_converged_vs_fixed``, ``linkarms_converged_vs_fixed``, ``reproduce_cold_s``, ``reproduce_warm_s``."""
    from jaxal.domains import linkarms

    plan = b.plan
    s = grid_settings(plan)
    _converged_vs_fixed(b, "grid_converged_vs_fixed", s, grid3d2d.build, plan.n_reps,
                        f"grid batch (3 goals x {len(s.experiment.methods)} methods x {plan.n_reps} repetitions) with "
                        "the stopping rules (FISTA + restart, reirl.tol / direction_tol, vi.tol)")
    if plan.name == "tiny":
        b.skip("linkarms_converged_vs_fixed", "--tiny")
        b.skip("reproduce_cold_s", "--tiny")
        b.skip("reproduce_warm_s", "--tiny")
        return
    sa = _linkarms_settings(plan)
    _converged_vs_fixed(b, "linkarms_converged_vs_fixed", sa, linkarms.build, plan.n_reps,
                        f"link-arms batch (2 conditions x {len(sa.experiment.methods)} methods x {plan.n_reps} "
                        "repetitions) with the stopping rules")
    _reproduce(b)
