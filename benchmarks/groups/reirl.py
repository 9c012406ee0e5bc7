"""Row 4, REIRL: one grid repetition's instances against the float64 reference (``reference.reirl_ref``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.cost import reirl_bytes, reirl_flops, reirl_work, xla_flops
from benchmarks.harness import Bench, alternate, med
from benchmarks.problems import REIRL_METHODS, grid_reirl_instances
from jaxal.core import reirl
from reference import reirl_ref


def bench_reirl(b: Bench) -> None:
    plan = b.plan
    s, F64, f64 = grid_reirl_instances(b)
    N, K = F64.shape
    F32, f32 = jnp.asarray(F64, jnp.float32), jnp.asarray(f64, jnp.float32)
    eps, step = jnp.float32(s.reirl.epsilon), jnp.float32(s.reirl.step_size)
    T, bt, chunk = s.reirl.n_iters, s.reirl.max_backtracks, s.reirl.ladder_chunk

    def solve(f, F, e, t0):
        res = reirl.reirl(f, F, reirl.REIRLHyper(e, t0), reirl.REIRLStatic(T, bt, chunk))
        return res.theta, res.ladder_chunks, res.n_iters

    ours = jax.jit(jax.vmap(solve, in_axes=(0, None, None, None))).lower(f32, F32, eps, step).compile()

    def numpy_one(f, return_info=False):
        return reirl_ref.reirl(f, F64, s.reirl.epsilon, s.reirl.step_size, T, bt, return_info=return_info)

    def numpy_loop():
        return np.stack([numpy_one(f) for f in f64])

    warm = [numpy_one(f, return_info=True) for f in f64]  # NumPy's warm-up, with its line-search candidates
    theta_np = np.stack([theta for theta, _ in warm])
    counts = {"candidates": sum(int(info["candidates"].sum()) for _, info in warm),
              "iterations": sum(info["n_iters"] for _, info in warm), "instances": len(warm)}
    cand = counts["candidates"] / max(counts["iterations"], 1)
    t = alternate({"ours": lambda: ours(f32, F32, eps, step), "numpy": lambda: (numpy_loop(), None)[1]}, plan.runs)
    theta, chunks, iters = ours(f32, F32, eps, step)
    iters_total, cand_total = reirl_work(iters, chunks, chunk)
    iters = np.asarray(iters)
    theta, chunks = np.asarray(theta, np.float64), float(np.mean(np.asarray(chunks)))
    ours_cand = (f"; jaxal ran {iters.tolist()} iterations (cap {T}) with {chunks:.2f} chunks of {chunk} candidates "
                 "per iteration")
    same_argmax = int(np.sum(np.argmax(theta, axis=1) == np.argmax(theta_np, axis=1)))
    rel = float(np.max(np.abs(theta - theta_np)) / max(np.max(np.abs(theta_np)), 1e-30))
    b.add("reirl_vs_numpy", med(t["ours"]), f"reference/reirl_ref.reirl (float64) in a loop x {len(f64)}",
          med(t["numpy"]), runs=plan.runs,
          what=f"REIRL, {len(f64)} instances of one repetition (3 goals x {', '.join(REIRL_METHODS)}), F [{N}, {K}] "
               f"one-hot counts, {T} iterations (vmap over the instances)",
          note=f"NumPy (plain proximal gradient, {counts['iterations'] // max(counts['instances'], 1)} iterations "
               f"an instance) evaluated {cand:.2f} line-search candidates per iteration{ours_cand}; argmax theta "
               f"equal in {same_argmax}/{len(f64)}, max|dtheta| / max|theta| = {rel:.2g}", candidates_per_iter=cand,
          iters=iters.tolist())
    work = {"reirl_iters": iters_total, "reirl_candidates": cand_total, "instances": len(f64),
            "iters_min": int(iters.min()), "iters_max": int(iters.max()), "chunk": chunk}
    flops = reirl_flops(N, K, iters_total, cand_total)
    b.shared["floor_reirl"] = (med(t["ours"]), flops, reirl_bytes(N, K, len(f64)), xla_flops(ours), work)
