"""Row 3b, the coupling's cost: ONE line-3 fit of the grid world (sec. IV-A, goal (12,12,12)) as ``Proposed`` makes it
(LSCDE on the n_c paired samples) against the coupled fit of ``Proposed (OT)`` (docs/alignment.md: fused GW of m
unpaired expert and m unpaired learner samples with the n_c pairs as anchors, the top-k pairs of each row, LSCDE on
the n_c + k m weighted pairs), and the coupling alone.

Both fits are the engine's own functions (``jaxal.engine.repetition.fit_point``, and ``couple_point`` then
``fit_coupled``) on one repetition's samples as the engine draws them (``shared_inputs``), each jitted with the
engine's compiler options; the compile is timed once, apart from the runs.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp

from benchmarks.harness import Bench, alternate, med
from benchmarks.problems import build_grid, dynamic, grid_settings
from jaxal import config
from jaxal.core.keys import repetition_keys
from jaxal.engine import repetition
from jaxal.engine.devices import compiler_options

GOAL = [12, 12, 12]  # Table III's goal, where docs/alignment.md measured the coupling's policy loss
METHODS = ["Proposed", "Proposed (OT)"]


def coupling_settings(plan, m: int) -> config.Settings:
    """The plan's grid settings at Table III's goal with ``Proposed`` and ``Proposed (OT)``, the plan's n_c paired
    samples and ``m`` unpaired samples per space (the alignment section's defaults otherwise: fused GW, top-3)."""
    return grid_settings(plan, 1, **{"domain.goals": [GOAL], "domain.n_paired": plan.coupling_paired,
                                     "experiment.methods": METHODS, "alignment.kind": "fgw",
                                     "alignment.n_unpaired": m})


def _compiled(fn, *args):
    """(fn jitted with the engine's compiler options and compiled for ``args``, compile seconds)."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn, compiler_options=compiler_options()).lower(*args).compile()
    return compiled, time.perf_counter() - t0


def _inputs(spec: repetition.RepetitionSpec, params, dyn, key):
    """The repetition's paired and unpaired samples and its centres' key, drawn as the engine draws them."""
    sh = repetition.shared_inputs(spec, params, dyn, key)
    return sh.x, sh.y, sh.k_centres, sh.x_u, sh.y_u


def _plain(spec: repetition.RepetitionSpec, dyn, x, y, k_centres, n_c):
    """Proposed's line 3 at a sweep point (its linear-regression map rides along, as in the engine)."""
    maps, _ = repetition.fit_point(spec, dyn, x, y, k_centres, n_c)
    return maps


def _coupled(spec: repetition.RepetitionSpec, dyn, x, y, k_centres, x_u, y_u, n_c, n_u):
    """Proposed (OT)'s line 3: the coupling, its top-k pairs and LSCDE on the weighted pairs."""
    shared = repetition.SharedInputs(x, y, None, k_centres, None, None, None, None, x_u, y_u)
    cp = repetition.couple_point(spec, dyn, shared, n_c, n_u)
    return repetition.fit_coupled(spec, dyn, shared, n_c, n_u, cp.plan), cp


def _couple(spec: repetition.RepetitionSpec, dyn, x, y, x_u, y_u, n_c, n_u):
    """The coupling alone, as ``fit_coupled`` is given it (``repetition.couple_point``)."""
    shared = repetition.SharedInputs(x, y, None, None, None, None, None, None, x_u, y_u)
    return repetition.couple_point(spec, dyn, shared, n_c, n_u)


def bench_coupling(b: Bench) -> None:
    plan = b.plan
    dom, _ = build_grid(coupling_settings(plan, max(plan.coupling_unpaired)))  # the domain does not depend on m
    key = repetition_keys(0, 1)[0]  # the first repetition of seed 0
    plain: dict = {}  # the plain fit does not depend on m: compiled once, timed beside every m's coupled fit
    for m in plan.coupling_unpaired:
        _bench_one(b, dom, key, m, plain)


def _bench_one(b: Bench, dom, key, m: int, plain: dict) -> None:
    """The three rows of ``m`` unpaired samples per space."""
    plan = b.plan
    n_c = plan.coupling_paired
    s = coupling_settings(plan, m)
    spec = repetition.repetition_spec(dom, s)
    assert spec.coupling_static is not None and not spec.per_dim
    dyn = dynamic(s)
    x, y, k_centres, x_u, y_u = jax.jit(lambda p, d, k: _inputs(spec, p, d, k))(dom.params, dyn, key)
    n_c_arr, n_u = jnp.asarray(n_c, jnp.int32), jnp.asarray(m, jnp.int32)  # traced, as at a sweep point
    if not plain:
        plain["fn"], plain["compile_s"] = _compiled(lambda *a: _plain(spec, *a), dyn, x, y, k_centres, n_c_arr)
    plain_fn, plain_compile = plain["fn"], plain["compile_s"]
    coupled_fn, coupled_compile = _compiled(lambda *a: _coupled(spec, *a), dyn, x, y, k_centres, x_u, y_u, n_c_arr,
                                            n_u)
    couple_fn, couple_compile = _compiled(lambda *a: _couple(spec, *a), dyn, x, y, x_u, y_u, n_c_arr, n_u)
    t = alternate({"plain": lambda: plain_fn(dyn, x, y, k_centres, n_c_arr),
                   "coupled": lambda: coupled_fn(dyn, x, y, k_centres, x_u, y_u, n_c_arr, n_u),
                   "couple": lambda: couple_fn(dyn, x, y, x_u, y_u, n_c_arr, n_u)}, plan.runs)
    _, fit_cp = coupled_fn(dyn, x, y, k_centres, x_u, y_u, n_c_arr, n_u)
    cp = couple_fn(dyn, x, y, x_u, y_u, n_c_arr, n_u)
    iters, converged = int(fit_cp.n_iters), bool(fit_cp.converged)
    alone_iters, alone_converged = int(cp.n_iters), bool(cp.converged)
    n_pairs = n_c + spec.top_k * m
    a = s.alignment
    what = (f"one line-3 fit, grid3d2d goal (12,12,12), repetition 0 of seed 0: {n_c} pairs + {m} unpaired expert and "
            f"{m} unpaired learner samples; fused GW (epsilon {a.epsilon:g}, alpha {a.fused_penalty:g}, outer "
            f"{a.min_iters}-{a.n_iters}, Sinkhorn <= {a.sinkhorn_iters}), top-{spec.top_k} pairs, LSCDE on {n_pairs} "
            f"weighted pairs with {min(s.lscde.n_kernels, n_pairs)} kernels")
    conv = f"coupling: {iters} outer iterations, {'converged' if converged else 'NOT converged (stopped on a cap)'}"
    if (alone_iters, alone_converged) != (iters, converged):
        conv += f" (the coupling alone: {alone_iters} outer iterations, converged {alone_converged})"
    counts = {"coupling_iters": iters, "coupling_converged": converged, "n_paired": n_c, "n_unpaired": m,
              "lscde_pairs": n_pairs}
    b.add(f"coupled_fit_m{m}_vs_lscde", med(t["coupled"]),
          f"Proposed's fit: LSCDE on the {n_c} pairs, {spec.n_kernels} kernels (repetition.fit_point)", med(t["plain"]),
          ratio=med(t["coupled"]) / med(t["plain"]), runs=plan.runs, what=what + " (repetition.fit_coupled)",
          note=f"ratio = coupled / plain (> 1: the coupled fit takes that many times as long); {conv}; the coupling "
               f"alone is {med(t['couple']) / med(t['coupled']):.0%} of the coupled fit", **counts,
          runs_s={"coupled": t["coupled"], "plain": t["plain"]})
    b.add(f"coupling_m{m}_s", med(t["couple"]), runs=plan.runs,
          what=f"the coupling alone (coupling.couple) of {m} x {m} unpaired samples with {n_c} anchors",
          note=f"coupling: {alone_iters} outer iterations, "
               f"{'converged' if alone_converged else 'NOT converged (stopped on a cap)'}",
          **{**counts, "coupling_iters": alone_iters, "coupling_converged": alone_converged}, runs_s=t["couple"])
    b.add(f"coupled_fit_m{m}_compile", coupled_compile, "compile of Proposed's fit", plain_compile,
          ratio=coupled_compile / plain_compile, runs=1,
          what=f"compile (lowering + XLA, the engine's compiler options) of coupled_fit_m{m}_vs_lscde's two fits",
          note=f"ratio = coupled / plain; the coupling alone compiled in {couple_compile:.2f} s; the plain fit is "
               "compiled once for every m", coupling_compile_s=couple_compile)
