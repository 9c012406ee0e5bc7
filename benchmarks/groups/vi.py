"""Row 2, value iteration: jaxal against vectorised NumPy and pymdptoolbox on the grid."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.harness import Bench, alternate, med
from jaxal.core import mdp


def _vi_sweeps_to_tolerance(next_state: np.ndarray, reward: np.ndarray, gamma: float, tol: float = 1e-6) -> int:
    V = np.zeros(next_state.shape[0])
    for sweep in range(1, 100_000):
        V_new = reward + gamma * V[next_state].max(axis=1)
        if np.max(np.abs(V_new - V)) < tol:
            return sweep
        V = V_new
    raise RuntimeError("value iteration did not reach the tolerance")


def bench_vi(b: Bench) -> None:
    import warnings

    import mdptoolbox.mdp
    import scipy.sparse as sp

    plan = b.plan
    gamma = 0.98
    shape = plan.vi_shape
    next_state, coords, _ = mdp.grid_next_state(shape)
    S, A = next_state.shape
    goal = int(np.ravel_multi_index(tuple(min(11, n - 1) for n in shape), shape))  # (12,12,12), 1-based
    r64 = np.zeros(S)
    r64[goal] = 1.0
    n_sweeps = _vi_sweeps_to_tolerance(next_state, r64, gamma)  # found once, then fixed for every side
    goals = np.linspace(0, S - 1, plan.vi_goals).astype(np.int64)
    R20 = np.zeros((len(goals), S), np.float32)
    R20[np.arange(len(goals)), goals] = 1.0
    r32 = r64.astype(np.float32)
    ns_j, r_j, R_j, g_j = jnp.asarray(next_state), jnp.asarray(r32), jnp.asarray(R20), jnp.float32(gamma)

    def vi(ns, r, g):  # tol 0: the sweeps stop early only at an exact float32 fixed point (counted for the floor)
        out = mdp.solve_values(ns, r, g, n_sweeps, 0.0)
        return out.values, out.residual, out.sweeps

    ours1 = jax.jit(vi).lower(ns_j, r_j, g_j).compile()
    ours20 = jax.jit(jax.vmap(vi, in_axes=(None, 0, None))).lower(ns_j, R_j, g_j).compile()

    def numpy_vi(R):  # vectorised NumPy, float32 as jaxal, the same fixed number of sweeps
        V = np.zeros_like(R)
        g = np.float32(gamma)
        for _ in range(n_sweeps):
            V = R + g * V[..., next_state].max(axis=-1)
        return V

    t = alternate({"ours1": lambda: ours1(ns_j, r_j, g_j), "np1": lambda: numpy_vi(r32),
                   "ours20": lambda: ours20(ns_j, R_j, g_j), "np20": lambda: numpy_vi(R20)}, plan.runs)
    what = f"value iteration on the {'x'.join(map(str, shape))} grid ({S} states x {A} actions, gamma {gamma}), " \
           f"{n_sweeps} sweeps (= first sweep with max|dV| < 1e-6 in float64, found once, then fixed)"
    swept = np.asarray(ours20(ns_j, R_j, g_j)[2])  # the sweeps each goal ran (its own count)
    ran = (f"; jaxal ran {swept.min()}-{swept.max()} sweeps (tol 0 stops only at an exact float32 fixed point), "
           f"NumPy all {n_sweeps}")
    b.add("vi1_vs_numpy", med(t["ours1"]), "vectorised NumPy (float32, same sweeps)", med(t["np1"]), runs=plan.runs,
          what=what + ", one goal", note=f"jit(mdp.solve_values), {int(ours1(ns_j, r_j, g_j)[2])} sweeps")
    b.add("vi20_vs_numpy", med(t["ours20"]), "vectorised NumPy over [goals, S] (float32)", med(t["np20"]),
          runs=plan.runs, what=what + f", {len(goals)} goals", note="jit(vmap(mdp.solve_values))" + ran)
    b.add("vi20_s", med(t["ours20"]), runs=plan.runs, what=what + f", {len(goals)} goals (vmap)")
    b.shared["vi"] = dict(S=S, A=A, n_sweeps=n_sweeps, goals=len(goals), seconds=med(t["ours20"]),
                          compiled=ours20, sweeps=int(swept.sum()), sweeps_min=int(swept.min()),
                          sweeps_max=int(swept.max()))

    # pymdptoolbox: sparse P[a] (S x S) and R[S, A]; its constructor is slow, so it is timed once.
    P = [sp.csr_matrix((np.ones(S), (np.arange(S), next_state[:, a])), shape=(S, S)) for a in range(A)]
    R = np.repeat(r64[:, None], A, axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its input check compares sparse matrices with 0 (SciPy warns)
        t0 = time.perf_counter()
        tb = mdptoolbox.mdp.ValueIteration(P, R, gamma, epsilon=0.01, max_iter=10 * n_sweeps)
        setup_s = time.perf_counter() - t0

        def tb_run():
            tb.V, tb.iter = np.zeros(S), 0
            tb.run()

        def tb_equal():
            V = np.zeros(S)
            for _ in range(n_sweeps):
                _, V = tb._bellmanOperator(V)
            return None

        t = alternate({"ours": lambda: ours1(ns_j, r_j, g_j), "tb": tb_run, "tb_eq": tb_equal}, plan.runs)
        V_tb_stop = np.asarray(tb.V)
        V_tb_eq = np.zeros(S)
        for _ in range(n_sweeps):
            _, V_tb_eq = tb._bellmanOperator(V_tb_eq)
    V_ours = np.asarray(ours1(ns_j, r_j, g_j)[0], np.float64)
    scale = float(np.max(np.abs(V_ours)))
    b.add("mdptoolbox_setup_s", setup_s, runs=1, what=f"pymdptoolbox ValueIteration constructor on {S} states",
          note="timed once (its input checks and iteration bound take this long every time)")
    b.add("vi1_vs_mdptoolbox", med(t["ours"]), "pymdptoolbox ValueIteration.run (its own stopping rule)",
          med(t["tb"]), runs=plan.runs, what=what + ", one goal",
          note=f"it stops after {tb.iter} sweeps on its span rule (ours runs {n_sweeps}): its V is the converged V "
               f"minus a constant, max|V_ours - V_tb| / max V = {np.max(np.abs(V_ours - V_tb_stop)) / scale:.2g}; "
               "run only, the setup is the row mdptoolbox_setup_s", toolbox_sweeps=int(tb.iter))
    b.add("vi1_vs_mdptoolbox_equal_sweeps", med(t["ours"]), f"pymdptoolbox's Bellman operator x {n_sweeps}",
          med(t["tb_eq"]), runs=plan.runs, what=what + ", one goal, equal sweeps",
          note=f"values at equal sweeps: max|V_ours(float32) - V_tb(float64)| / max V = "
               f"{np.max(np.abs(V_ours - V_tb_eq)) / scale:.2g}")
