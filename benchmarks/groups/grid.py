"""Row 1, the grid experiment (paper sec. IV-A): the batch against a Python loop over its repetitions (and over its
conditions) and against the float64 NumPy reference; then the batch's chunks and its looped against vmapped
repetitions."""

from __future__ import annotations

from benchmarks.cost import grid_work
from benchmarks.harness import Bench, alternate, med, time_call
from benchmarks.problems import build_grid, compile_batch, compile_one, dynamic, grid_settings, ref_settings
from jaxal import experiment, progress
from reference import grid_ref


def bench_grid(b: Bench) -> None:
    plan = b.plan
    s = grid_settings(plan)
    dom, build_s = build_grid(s)
    b.shared.update(grid_settings=s, grid_domain=dom)
    b.add("grid_build_s", build_s, runs=1, what="grid domain build (tables, optimal policies, loss table)",
          note="once; not part of any run time below")
    n_reps = plan.n_reps
    run_batch, compile_batch_s = compile_batch(dom, s, n_reps)
    one, compile_one_s = compile_one(dom, s)
    cache = ("persistent compilation cache: the cold CLI run's (a hit when the programs match)" if plan.share_cache
             else "persistent compilation cache off")
    b.add("grid_compile_vs_loop", compile_batch_s, "compile of jit(make_repetition) (one repetition)",
          compile_one_s, what=f"compile of the batch over {n_reps} repetitions",
          note=f"each compiled once in this process, {cache}", runs=1)

    # The loop over repetitions x conditions uses ONE jitted function of a one-goal domain for every goal.
    goals = tuple(tuple(g) for g in s.domain.goals)
    dyn = dynamic(s)
    keys = experiment.repetition_keys(s.experiment.seed, n_reps)
    loop_keys = [keys[r] for r in range(min(plan.loop_reps, n_reps))]
    last = {}

    def batch():
        last["out"] = run_batch()  # kept for jaxal's own line-search count (the floor row's note)
        return last["out"]

    fns = {"batch": batch}

    def loop():
        return [one(dom.params, dyn, k) for k in loop_keys]

    fns["loop"] = loop
    if plan.cond_loop:
        dom_goal = [build_grid(grid_settings(plan, **{"domain.goals": [list(g)]}))[0] for g in goals]
        s1 = grid_settings(plan, **{"domain.goals": [list(goals[0])]})
        one_goal, compile_goal_s = compile_one(dom_goal[0], s1)
        dyn1 = dynamic(s1)

        def cond_loop():
            return [one_goal(d.params, dyn1, k) for k in loop_keys for d in dom_goal]

        fns["cond_loop"] = cond_loop

    # (b) the float64 NumPy reference, sequential, on fewer repetitions.
    st = ref_settings(s)
    methods = s.experiment.methods

    def numpy_ref():
        return grid_ref.run_table1(s.experiment.seed, plan.numpy_reps, st, methods, s.domain.n_paired)

    # NumPy's warm-up (fills grid_ref's caches of optimal policies); its REIRL runs report the line-search
    # candidates they evaluated.
    ref_runs = [m for runs in numpy_ref()["results"].values() for r in runs for m in r["methods"].values()]
    cand = sum(m["reirl_candidates"] for m in ref_runs) / max(sum(m["reirl_iters"] for m in ref_runs), 1)
    warm = tuple(fns)
    fns["numpy"] = lambda: (numpy_ref(), None)[1]
    t = alternate(fns, plan.runs, warmup=warm)
    batch_s = med(t["batch"])
    per_rep = batch_s / n_reps
    work = grid_work(last["out"][0], s.reirl.ladder_chunk)  # what the last timed run made
    b.shared.update(grid_batch_s=batch_s, grid_one=one, grid_batch_runs=t["batch"],
                    floor_grid=(s, n_reps, batch_s, cand, work))
    C, M = len(goals), len(s.experiment.methods)
    b.add("grid_batch_s", batch_s, runs=plan.runs,
          what=f"the grid experiment as ONE jitted batch: {C} conditions x {M} methods x {n_reps} repetitions",
          note=f"run only (compile {compile_batch_s:.1f} s apart); {M} methods (the paper's 3, and jaxal's "
               "Proposed (density) and LinearRegression)")
    sub = (f"seconds per repetition: the loop ran the same {n_reps} repetition keys as the batch"
           if plan.loop_reps >= n_reps else f"seconds per repetition: the loop ran {plan.loop_reps} of the {n_reps} "
           "repetition keys per run (a repetition's cost depends on its data, so a subset is a noisy estimate)")
    b.add("grid_batch_vs_loop", per_rep, "Python loop over repetitions of jit(make_repetition)",
          med(t["loop"]) / plan.loop_reps, runs=plan.runs,
          what="grid experiment per repetition: batch vs loop over repetitions (conditions and methods inside)",
          note=sub)
    if not plan.cond_loop:
        b.skip("grid_batch_vs_condloop", f"--{plan.name}")
    else:
        b.add("grid_batch_vs_condloop", per_rep, "Python loop over repetitions x conditions (one-goal jit)",
              med(t["cond_loop"]) / plan.loop_reps, runs=plan.runs,
              what=f"grid experiment per repetition: batch vs loop over repetitions and the {C} conditions",
              note=f"{sub}; one jitted one-goal function (compile {compile_goal_s:.1f} s) called with each goal's "
                   "params, so the LSCDE fit and REIRL samples are recomputed per condition, as a naive loop would")
    b.add("grid_batch_vs_numpy", per_rep, "reference/grid_ref.py (float64 NumPy, sequential)",
          med(t["numpy"]) / plan.numpy_reps, runs=plan.runs,
          what="grid experiment per repetition: batch vs the NumPy reference",
          note=f"seconds per repetition ({C} conditions x {M} methods each): the batch ran {n_reps} repetitions, "
               f"NumPy {plan.numpy_reps} per run (single-threaded BLAS); its caches of optimal policies were "
               "filled by a warm-up run, as jaxal's build fills its tables")


def bench_progress(b: Bench) -> None:
    """The batch in its default chunks of repetitions (one call each, each logged when done) against one call over
    all the repetitions, and the repetitions looped (the default) against vmapped; the chunks change no number
    (tests/test_experiment.py)."""
    plan = b.plan
    s, dom = b.shared["grid_settings"], b.shared["grid_domain"]
    n_reps = plan.n_reps
    chunk = progress.chunk_size(n_reps)
    default, compile_loop = compile_batch(dom, s, n_reps)
    one_vmap, _ = compile_batch(dom, s, n_reps, max_batch=n_reps)
    vmapped, compile_vmap = compile_batch(dom, s, n_reps, repetitions="vmap")
    fns = {"default": default, "one vmap": one_vmap, "vmapped": vmapped}
    first = {k: time_call(f) for k, f in fns.items()}
    t = alternate(fns, plan.runs, warmup=False)
    b.add("grid_loop_vs_vmap_reps", med(t["default"]), "the repetitions of each chunk vmapped "
          "(experiment.repetitions=vmap)", med(t["vmapped"]), runs=plan.runs,
          what=f"the grid batch of {n_reps} repetitions, each chunk's repetitions one after another (the default: "
               "a repetition's numbers depend on its key only)",
          note=f"run only; compile {compile_loop:.1f} s vs {compile_vmap:.1f} s")
    b.add("grid_chunks_vs_one_vmap", med(t["default"]), "all the repetitions in one call (silent)",
          med(t["one vmap"]), runs=plan.runs,
          what=f"the grid batch of {n_reps} repetitions in its default chunks of {chunk}, one call each, logging "
               "each chunk's progress",
          note=f"run only; first call {first['default']:.3f} s vs {first['one vmap']:.3f} s")
