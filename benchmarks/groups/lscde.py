"""Row 3, LSCDE: the cross-validated fit against the float64 reference (``reference.lscde_ref``), and the
per-dimension search against the shared cross-validation."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.cost import lscde_flops, per_dim_flops, xla_flops
from benchmarks.harness import Bench, alternate, med
from jaxal.core import lscde
from reference import lscde_ref


def bench_lscde(b: Bench) -> None:
    plan = b.plan
    n = b_ = plan.lscde_n
    n_folds = 5
    s = lscde.LSCDEConfig()
    sigma_grid, lambda_grid = plan.lscde_grids or (s.sigma_grid, s.lambda_grid)
    rng = np.random.default_rng(0)
    coords = np.stack(np.unravel_index(np.arange(225), (15, 15)), axis=1) + 1.0
    X, Y = [], []
    for _ in range(plan.lscde_reps):  # the grid's paired samples: y uniform on the agent states, x = (y, z)
        y = coords[rng.integers(225, size=n)]
        X.append(np.column_stack([y, rng.integers(1, 16, size=n)]).astype(np.float64))
        Y.append(y)
    X, Y = np.stack(X), np.stack(Y)
    keys = jax.random.split(jax.random.key(0), plan.lscde_reps)  # each repetition's centres (the stage's entry)
    Xj, Yj = jnp.asarray(X, jnp.float32), jnp.asarray(Y, jnp.float32)
    sg, lg = jnp.asarray(sigma_grid, jnp.float32), jnp.asarray(lambda_grid, jnp.float32)
    hyper = lscde.LSCDEHyper(sg, lg)
    static = lscde.LSCDEStatic(n_folds, n_kernels=b_, per_dim_passes=s.per_dim_passes, per_dim_step=s.per_dim_step,
                               per_dim_tol=s.per_dim_tol, per_dim_scale_range=s.per_dim_scale_range)

    def prepare(k, x, y):  # the samples' folds (by index) and centres, as the engine and the API fit them
        return lscde.fit_data(k, x, y, None, static)

    data_R = jax.jit(jax.vmap(lambda k, x, y: prepare(k, x, y)[0]))(keys, Xj, Yj)
    fold_np, Cidx = np.asarray(data_R.fold_ids[0]), np.asarray(data_R.centre_idx)

    def fit(k, x, y):
        data, st = prepare(k, x, y)
        model, cv = lscde.cross_validate(data, hyper, st)
        return model.alpha, cv.sigma_index, cv.lambda_index

    ours1 = jax.jit(fit).lower(keys[0], Xj[0], Yj[0]).compile()
    oursR = jax.jit(jax.vmap(fit)).lower(keys, Xj, Yj).compile()

    def fit_per_dim(k, x, y):  # the shared CV, then the per-dimension search from its optimum (Proposed (per-dim))
        data, st = prepare(k, x, y)
        _, cv = lscde.cross_validate(data, hyper, st)
        model, pd = lscde.refine_per_dim(data, cv, hyper, st)
        return model.alpha, pd.scales, pd.steps, pd.score, pd.shared_score

    pdR = jax.jit(jax.vmap(fit_per_dim)).lower(keys, Xj, Yj).compile()

    def np_fit(r):
        return lscde_ref.fit_cv(X[r], Y[r], fold_np, Cidx[r], sigma_grid, lambda_grid, n_folds)

    def np_all():
        return [np_fit(r) for r in range(plan.lscde_reps)]

    t = alternate({"ours1": lambda: ours1(keys[0], Xj[0], Yj[0]), "np1": lambda: (np_fit(0), None)[1],
                   "oursR": lambda: oursR(keys, Xj, Yj), "npR": lambda: (np_all(), None)[1],
                   "pdR": lambda: pdR(keys, Xj, Yj)}, plan.runs)
    _, si, li = oursR(keys, Xj, Yj)
    ref = np_all()
    same = sum(int(np.isclose(sigma_grid[int(si[r])], m["sigma"]) and np.isclose(lambda_grid[int(li[r])], m["lam"]))
               for r, m in enumerate(ref))
    what = (f"LSCDE {n_folds}-fold CV over {len(sigma_grid)} sigmas x {len(lambda_grid)} lambdas and the refit, "
            f"{n} samples, {b_} kernels")
    algo = "NumPy solves (H + lambda I) alpha = h once per (sigma, fold, lambda): the same closed form"
    b.add("lscde1_vs_numpy", med(t["ours1"]), "reference/lscde_ref.fit_cv (float64)", med(t["np1"]),
          runs=plan.runs, what=what + ", one repetition", note=f"jit(lscde.cross_validate); {algo}")
    b.add("lscde20_vs_numpy", med(t["oursR"]), f"lscde_ref.fit_cv in a loop x {plan.lscde_reps}", med(t["npR"]),
          runs=plan.runs, what=what + f", {plan.lscde_reps} repetitions (vmap)",
          note=f"same (sigma, lambda) chosen in {same}/{plan.lscde_reps}; {algo}")
    flops = plan.lscde_reps * lscde_flops(n, b_, 3, 2, len(sigma_grid), n_folds, len(lambda_grid))
    nbytes = 4.0 * plan.lscde_reps * (n * 5 + b_ + 2 * b_)  # samples and centres in, alpha and choices out
    b.shared["floor_lscde"] = (med(t["oursR"]), flops, nbytes, xla_flops(oursR), plan.lscde_reps)
    _, _, pd_steps, pd_score, pd_shared = (np.asarray(a) for a in pdR(keys, Xj, Yj))
    # the floor counts the visits the run made, from its own diagnostics (the cap is per_dim_passes x 6 coordinates)
    b.add("lscde20_per_dim", med(t["pdR"]), "lscde20 (the shared CV alone)", med(t["oursR"]),
          ratio=med(t["pdR"]) / med(t["oursR"]), runs=plan.runs,
          what=what + f", then the per-dimension compass search (at most {s.per_dim_passes} passes x 6 coordinates, "
                      f"one width vector at one lambda a visit, then the lambda grid), {plan.lscde_reps} "
                      "repetitions (vmap)",
          note=f"ratio = per-dim / shared; coordinate visits per repetition: median "
               f"{int(np.median(pd_steps))} (min {int(pd_steps.min())}, max {int(pd_steps.max())}); mean CV score "
               f"{float(pd_score.mean()):.3f} against the shared optimum's {float(pd_shared.mean()):.3f}, lower in "
               f"{int((pd_score < pd_shared).sum())}/{plan.lscde_reps}")
    pd_flops = flops + sum(per_dim_flops(n, b_, 3, 2, n_folds, len(lambda_grid), int(k)) for k in pd_steps)
    b.shared["floor_lscde_per_dim"] = (med(t["pdR"]), pd_flops, nbytes, xla_flops(pdR), plan.lscde_reps)
