"""Row 6, the floors: the machine's matmul rate and copy bandwidth, measured in the same run, and each counted
row against its floor (the cost models of benchmarks/cost.py)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.cost import FLOOR, floor_seconds, grid_flops, vi_bytes, vi_flops
from benchmarks.harness import Bench, alternate, fmt, med


def machine_rates(b: Bench) -> dict:
    """The machine's float32 matmul rate and copy bandwidth through jax (medians), for the floor rows."""
    n = b.plan.matmul_n
    x = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    y = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
    matmul = jax.jit(lambda a, c: a @ c).lower(x, y).compile()
    size = b.plan.copy_mib * 2**20 // 4
    z = jnp.ones((size,), jnp.float32)
    copy_fn = jax.jit(lambda a: a + 1.0).lower(z).compile()  # reads and writes every element once
    t = alternate({"matmul": lambda: matmul(x, y), "copy": lambda: copy_fn(z)}, max(b.plan.runs, 5))
    rates = {"matmul_flops_per_s": 2.0 * n**3 / med(t["matmul"]), "copy_bytes_per_s": 2.0 * 4 * size / med(t["copy"])}
    b.add("machine_matmul", med(t["matmul"]), runs=len(t["matmul"]), what=f"float32 matmul {n} x {n} through jax",
          note=f"{rates['matmul_flops_per_s'] / 1e9:.1f} GFLOP/s (2 n^3 flops)",
          gflops=rates["matmul_flops_per_s"] / 1e9)
    b.add("machine_copy", med(t["copy"]), runs=len(t["copy"]), what=f"x + 1 over {b.plan.copy_mib} MiB float32",
          note=f"{rates['copy_bytes_per_s'] / 1e9:.1f} GB/s (read + write)",
          gbytes_per_s=rates["copy_bytes_per_s"] / 1e9)
    return rates


def _add_floor(b: Bench, id_: str, seconds: float, flops: float, nbytes: float, rates: dict, runs: int, *, what: str,
               note: str, **extra) -> None:
    """The row ``id_``: ``seconds`` against the floor of ``flops`` and ``nbytes`` at the measured ``rates``."""
    floor = floor_seconds(flops, nbytes, rates)
    b.add(id_, seconds, FLOOR, floor, ratio=seconds / floor, runs=runs, what=what, note=note, flops=flops,
          bytes=nbytes, **extra)


def bench_floors(b: Bench, rates: dict) -> None:
    pending = b.shared.get("floor_grid")
    if pending is not None:
        s, n_reps, batch_s, cand, work = pending
        parts = grid_flops(s, n_reps, work)
        flops = sum(parts.values())
        nbytes = 4.0 * n_reps * 3 * len(s.experiment.methods) * int(np.prod(s.domain.agent_shape)) * 2  # theta out
        share = ", ".join(f"{k} {v / flops:.0%}" for k, v in parts.items() if v > 0)
        n = work["instances"]
        _add_floor(b, "floor_grid_batch", batch_s, flops, nbytes, rates, len(b.shared["grid_batch_runs"]),
                   what="grid batch (grid_batch_s) against its floor",
                   note=f"{flops:.3g} flops ({share}; counted from what the run made: {n} REIRL instances, "
                        f"{work['reirl_iters'] / n:.1f} iterations and {work['reirl_candidates'] / n:.1f} line-search "
                        f"candidates each on average (chunks of {s.reirl.ladder_chunk}; NumPy needed {cand:.2f} per "
                        f"iteration), {work['vi_sweeps'] / n:.1f} value-iteration sweeps each), {nbytes:.3g} bytes; "
                        "ratio = achieved / floor", flops_parts=parts, counted=work)
    elif "grid" in b.groups:
        b.skip("floor_grid_batch", "no grid row")
    for key, row, what, counted in (
        ("floor_lscde", "floor_lscde20", "LSCDE CV, {reps} repetitions (lscde20_vs_numpy)",
         "per (sigma, fold) one (4/3) b^3 tridiagonal reduction serving every lambda"),
        ("floor_lscde_per_dim", "floor_lscde20_per_dim",
         "LSCDE CV and the per-dimension search, {reps} repetitions (lscde20_per_dim)",
         "lscde_flops for the shared CV plus per_dim_flops for each coordinate visit the run made"),
    ):
        if key not in b.shared:
            continue
        seconds, flops, nbytes, xla, reps = b.shared[key]
        _add_floor(b, row, seconds, flops, nbytes, rates, b.plan.runs,
                   what=what.format(reps=reps) + " against its floor",
                   note=f"{flops:.3g} flops ({counted}), {nbytes:.3g} bytes; XLA counts {fmt(xla)} flops, LAPACK calls "
                        "(eigh, Cholesky) not included; ratio = achieved / floor", xla_flops=xla)
    if "floor_reirl" in b.shared:
        seconds, flops, nbytes, xla, work = b.shared["floor_reirl"]
        n = work["instances"]
        _add_floor(b, "floor_reirl", seconds, flops, nbytes, rates, b.plan.runs,
                   what=f"REIRL, {n} instances (reirl_vs_numpy) against its floor",
                   note=f"{flops:.3g} flops (counted from what the run made: {work['reirl_iters']} iterations in all "
                        f"({work['iters_min']}-{work['iters_max']} an instance) x 1 gradient, and "
                        f"{work['reirl_candidates']} line-search candidates evaluated ({work['chunk']} per product), "
                        f"2NK each), {nbytes:.3g} bytes; XLA counts {fmt(xla)} flops (each loop body once); ratio = "
                        "achieved / floor", xla_flops=xla, counted=work)
    if "vi" in b.shared:
        v = b.shared["vi"]
        flops = vi_flops(v["S"], v["A"], v["sweeps"])
        nbytes = vi_bytes(v["S"], v["A"], v["goals"])
        _add_floor(b, "floor_vi20", v["seconds"], flops, nbytes, rates, b.plan.runs,
                   what=f"value iteration, {v['goals']} goals (vi20_s) against its floor",
                   note=f"{flops:.3g} flops (counted from what the run made: {v['sweeps']} sweeps in all, "
                        f"{v['sweeps_min']}-{v['sweeps_max']} a goal, cap {v['n_sweeps']}), {nbytes:.3g} bytes (the "
                        "gathers cannot run at the matmul rate: this floor is far below what a gather-max can reach); "
                        "ratio = achieved / floor",
                   counted={"vi_sweeps": v["sweeps"], "goals": v["goals"], "cap": v["n_sweeps"]})
