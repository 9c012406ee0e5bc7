"""The cost models of the floor rows (``floor_<row>``, docs/bench.md).

Flops count a multiply, an add, a comparison or an exp as one; bytes count what must cross memory at least once
(inputs read once, outputs written once). Both are lower bounds of the work, counted from the shapes and from the
loops a timed run made (its own diagnostics), never from a cap; the floor in seconds is
max(flops / matmul rate, bytes / copy bandwidth), with both rates measured in the same run (groups/floors.py).
"""

from __future__ import annotations

import numpy as np

from jaxal import config
from jaxal.engine import plan as engine_plan

FLOOR = "floor: max(flops / matmul rate, bytes / copy rate)"


def reirl_flops(n: int, k: int, iters: float, candidates: float) -> float:
    """REIRL instances against F [N, K] that ran ``iters`` iterations and evaluated ``candidates`` line-search
    candidates in all (the run's own counts, ``reirl_work``): per iteration the gradient F^T softmax(F y) (2NK,
    softmax ~4N, K; F y is carried, a combination of F theta and F theta_prev), per candidate the prox step (5K),
    F cand (2NK), logsumexp (3N), the test (5K)."""
    return iters * (2 * n * k + 4 * n + k) + candidates * (2 * n * k + 3 * n + 10 * k)


def reirl_work(n_iters, ladder_chunks, chunk: int) -> tuple[int, int]:
    """(iterations, candidates) that REIRL runs made, from their own diagnostics: ``n_iters`` per instance and
    ``ladder_chunks`` (the mean number of [chunk, K] x [K, N] products per iteration), so chunk x ladder_chunks x
    n_iters candidates were evaluated (all of a chunk, the one accepted and those after it)."""
    it = np.asarray(n_iters, np.float64)
    chunks = np.rint(np.asarray(ladder_chunks, np.float64) * it)  # the exact integer total, from a float32 mean
    return int(it.sum()), int(chunk * chunks.sum())


def reirl_bytes(n: int, k: int, instances: int) -> float:
    """F read once (shared by the vmapped instances), each f_hat read and theta written once (float32)."""
    return 4.0 * (n * k + 2 * instances * k)


def lscde_flops(n: int, b: int, dx: int, dy: int, n_sigma: int, n_folds: int, n_lambda: int) -> float:
    """LSCDE 5-fold CV over sigma x lambda and the refit, for n samples and b kernels (docs/design.md 3.1).

    Per (sigma, fold): the kernels k(x, u) [n, b] (3 dx + 2 each) and k(y, v) (3 dy + 2), k(v, v') [b, b]
    (3 dy + 2); H = kvv * (K_train^T K_train) (2 n_train b^2 + 2 b^2), h (2 n_train b); one symmetric
    tridiagonal reduction (4/3) b^3 serves every lambda (Householder reflectors applied to h and back per
    lambda, 4 b^2 each); per lambda the held-out score, two logsumexps over b per held-out sample (6 n_test b).
    The refit: the same kernels and H on all n samples and one Cholesky solve (b^3 / 3 + 2 b^2).
    """
    n_test = n / n_folds
    n_train = n - n_test
    kernels = n * b * (3 * dx + 2) + n * b * (3 * dy + 2) + b * b * (3 * dy + 2)
    per_fold = kernels + 2 * n_train * b * b + 2 * b * b + 2 * n_train * b + (4 / 3) * b**3
    per_fold += n_lambda * (4 * b * b + 6 * n_test * b)
    refit = kernels + 2 * n * b * b + 2 * b * b + 2 * n * b + b**3 / 3 + 2 * b * b
    return n_sigma * n_folds * per_fold + refit


def width_cv_flops(n: int, b: int, dx: int, dy: int, n_folds: int, n_lambda: int) -> float:
    """The CV score of one width vector at n_lambda lambdas (``lscde._fold_scores``, as one sigma of the shared CV
    in ``lscde_flops`` without the refit): per fold the kernels, H and h, and the cheaper exact solve for the
    lambdas: one (4/3) b^3 tridiagonal reduction serving them all, or a Cholesky factorisation per lambda
    (b^3 / 3 + 2 b^2 each), which is cheaper below four lambdas; per lambda the held-out score (6 n_test b)."""
    n_test = n / n_folds
    n_train = n - n_test
    kernels = n * b * (3 * dx + 2) + n * b * (3 * dy + 2) + b * b * (3 * dy + 2)
    solves = min((4 / 3) * b**3 + n_lambda * 4 * b * b, n_lambda * (b**3 / 3 + 2 * b * b))
    per_fold = kernels + 2 * n_train * b * b + 2 * b * b + 2 * n_train * b + solves + n_lambda * 6 * n_test * b
    return n_folds * per_fold


def per_dim_flops(n: int, b: int, dx: int, dy: int, n_folds: int, n_lambda: int, coordinate_steps: int) -> float:
    """The per-dimension search after the shared CV (``lscde.refine_per_dim``): one candidate width vector at one
    lambda per coordinate visit it made, the final pass over the lambda grid, and the refit (b^3 / 3 + the
    kernels and H on all n samples)."""
    step = width_cv_flops(n, b, dx, dy, n_folds, 1)
    final = width_cv_flops(n, b, dx, dy, n_folds, n_lambda)
    kernels = n * b * (3 * dx + 2) + n * b * (3 * dy + 2) + b * b * (3 * dy + 2)
    refit = kernels + 2 * n * b * b + 2 * b * b + 2 * n * b + b**3 / 3 + 2 * b * b
    return coordinate_steps * step + final + refit


def vi_flops(n_states: int, n_actions: int, sweeps: int) -> float:
    """Value iteration: per sweep and state, A gathered successor values, A - 1 comparisons, gamma * and R +."""
    return sweeps * n_states * (n_actions + 1)


def vi_bytes(n_states: int, n_actions: int, goals: int) -> float:
    """The int32 next-state table once, each reward read and each V written once (float32)."""
    return 4.0 * (n_states * n_actions + 2 * goals * n_states)


def grid_work(out: dict, chunk: int) -> dict:
    """What a grid batch's run made, from its outputs (``engine.batch.compile_batch``'s ``run()[0]``): REIRL
    iterations and line-search candidates (``reirl_work``) and value-iteration sweeps, summed over every instance
    (repetitions x sweep points x conditions x methods), and the number of instances."""
    iters, cand = reirl_work(out["reirl_iters"], out["reirl_ladder_chunks"], chunk)
    sweeps = np.asarray(out["vi_sweeps"])
    return {"reirl_iters": iters, "reirl_candidates": cand, "vi_sweeps": int(sweeps.sum()),
            "instances": int(np.asarray(out["reirl_iters"]).size)}


def grid_flops(s: config.Settings, n_reps: int, work: dict, n_conditions: int = 3) -> dict:
    """The grid experiment's floor, by component, for n_reps repetitions (docs/design.md 4.1; shapes from ``s``,
    the counts of the loops from ``work``, what the run made: ``grid_work``).

    Per repetition and sweep point: one LSCDE CV fit (``lscde_flops``); C x M REIRL instances (``reirl_flops`` with
    the iterations and candidates the run made); per instance the evaluation: value iteration on the agent grid for
    the sweeps it ran, R_hat = psi theta (2 S K), Q (2 S A), the greedy rollout of H steps from every state (S H) and
    pointer-doubling policy evaluation (12 doublings, ~3 S each); per condition the mappings of the M x H
    demonstration samples: eq. 7's weights over b kernels (3 dx + 4 each), the nearest agent state (S (3 dy + 1))
    for Proposed and LinearRegression, the kernel table [b, S] (3 dy + 2 each) and one [b] x [b, S] product per
    sample for Proposed (density), the discounted sum (2 K per sample and method); the sampled trajectories:
    N x H steps, and the demonstrations, of a categorical over A actions (~5 A flops a step).
    """
    d = s.domain
    methods = s.experiment.methods
    n_agent = int(np.prod(d.agent_shape))
    a_agent = 3 ** len(d.agent_shape)
    a_expert = 3 ** len(d.expert_shape)
    dx, dy = len(d.expert_shape), len(d.agent_shape)
    sweep = engine_plan.sweep_values(s)
    k = n_agent  # onehot features
    instances = n_conditions * len(methods)
    if work["instances"] != n_reps * len(sweep) * instances:
        raise ValueError(f"grid_flops: {work['instances']} REIRL instances in the run's outputs, expected "
                         f"{n_reps} x {len(sweep)} x {instances}")
    lc = s.lscde
    lscde_f = sum(lscde_flops(n, min(lc.n_kernels, n), dx, dy, len(lc.sigma_grid), lc.n_folds, len(lc.lambda_grid))
                  for n in sweep)
    evaluate = 2 * n_agent * k + 2 * n_agent * a_agent + n_agent * d.horizon + 12 * 3 * n_agent
    samples = d.n_demos * d.horizon
    mapping_f = 0.0
    for n in sweep:
        b = min(lc.n_kernels, n)
        per_condition = 0.0
        if "Proposed" in methods:
            per_condition += samples * (b * (3 * dx + 4) + n_agent * (3 * dy + 1) + 2 * k)
        if "Proposed (density)" in methods:
            per_condition += samples * (b * (3 * dx + 4) + 2 * b * n_agent + 2 * k) + b * n_agent * (3 * dy + 2)
        if "LinearRegression" in methods:
            per_condition += samples * (2 * dx * dy + n_agent * (3 * dy + 1) + 2 * k)
        mapping_f += n_conditions * per_condition
    sampling_f = 5 * d.horizon * (s.reirl.n_samples * a_agent + n_conditions * d.n_demos * (a_expert + 2 * a_agent))
    per_rep = {"lscde": lscde_f, "mapping": mapping_f, "sampling": sampling_f}
    out = {name: n_reps * v for name, v in per_rep.items()}
    out["reirl"] = reirl_flops(s.reirl.n_samples, k, work["reirl_iters"], work["reirl_candidates"])
    out["evaluate"] = vi_flops(n_agent, a_agent, work["vi_sweeps"]) + work["instances"] * evaluate
    return {name: out[name] for name in ("lscde", "reirl", "evaluate", "mapping", "sampling")}


def floor_seconds(flops: float, nbytes: float, rates: dict) -> float:
    return max(flops / rates["matmul_flops_per_s"], nbytes / rates["copy_bytes_per_s"])


def xla_flops(compiled) -> float | None:
    """XLA's own flop count of a compiled function (loop bodies counted once, LAPACK calls not at all)."""
    try:
        cost = compiled.cost_analysis()
        cost = cost[0] if isinstance(cost, list | tuple) else cost
        return float(cost.get("flops")) if cost and cost.get("flops") is not None else None
    except Exception:  # cost analysis is best effort and differs between jax versions
        return None
