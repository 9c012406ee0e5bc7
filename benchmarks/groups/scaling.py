"""Row 5, scaling: the grid experiment's run time against its number of repetitions and its grid size."""

from __future__ import annotations

from benchmarks.harness import Bench, alternate, med
from benchmarks.problems import PAPER_GOALS, build_grid, compile_batch, compile_one, dynamic, grid_settings
from jaxal import experiment


def _scaled_goals(n: int, expert_shape: tuple) -> list:
    return [[max(1, round(g[0] * n / 15)), max(1, round(g[1] * n / 15)), max(1, round(g[2] * expert_shape[2] / 15))]
            for g in PAPER_GOALS]


def bench_scaling(b: Bench) -> dict:
    plan = b.plan
    s = b.shared.get("grid_settings") or grid_settings(plan)
    dom = b.shared.get("grid_domain") or build_grid(s)[0]
    M = len(s.experiment.methods)
    out = {"reps": [], "grids": []}
    budget = plan.budget_s

    def over_budget(id_: str, predicted: float, basis: str) -> bool:
        if budget <= 0 or predicted <= budget:
            return False
        b.skip(id_, f"one run predicted to take {predicted:.0f} s ({basis}) > the budget of {budget:.0f} s; "
                    "--budget 0 runs it")
        return True

    for n in plan.scaling_reps:
        note = ""
        if out["reps"] and not (n == plan.n_reps and "grid_batch_s" in b.shared):
            m, sec = out["reps"][-1]
            if over_budget(f"scale_reps_{n}", sec / m * n, f"scale_reps_{m}'s {sec / m:.3g} s per repetition x {n}"):
                continue
        if n == plan.n_reps and "grid_batch_s" in b.shared:
            seconds, runs, compile_s = b.shared["grid_batch_s"], len(b.shared["grid_batch_runs"]), None
            note = "the batch of grid_batch_s"
        elif n == 1:
            one = b.shared.get("grid_one") or compile_one(dom, s)[0]
            key, dyn = experiment.repetition_keys(s.experiment.seed, 1)[0], dynamic(s)
            t = alternate({"one": lambda one=one, key=key, dyn=dyn: one(dom.params, dyn, key)}, plan.runs)
            seconds, runs, compile_s = med(t["one"]), plan.runs, None
            note = "jit(make_repetition): one repetition, no vmap"
        else:
            big = n > 20
            max_batch = 80 if n > 80 else None
            fn, compile_s = compile_batch(dom, s, n, max_batch)
            t = alternate({"batch": fn}, plan.big_runs if big else plan.runs, warmup=not big)
            seconds, runs = med(t["batch"]), len(t["batch"])
            note = f"compile {compile_s:.1f} s" + (", no warm-up run (each run is long)" if big else "")
            if max_batch:
                note += f", experiment.max_batch={max_batch} (chunks of {max_batch})"
            del fn
        b.add(f"scale_reps_{n}", seconds, runs=runs, what=f"grid experiment (3 x {M} x {n} repetitions), run",
              note=f"{seconds / n:.3g} s per repetition; {note}", per_rep=seconds / n)
        out["reps"].append((n, seconds))
    for side, expert_shape, n_reps, runs in plan.scaling_grids:
        if side == 15 and tuple(expert_shape) == (15, 15, 15):
            match = [sec for n, sec in out["reps"] if n == n_reps]
            if match:
                seconds, runs_done, build_s = match[0], runs, None
                b.add(f"scale_grid_{side}x{side}", seconds, runs=runs_done,
                      what=f"grid experiment, agent {side}x{side}, expert {'x'.join(map(str, expert_shape))}, "
                           f"{n_reps} repetitions", note=f"= scale_reps_{n_reps}; {seconds / n_reps:.3g} s per "
                                                         "repetition", per_rep=seconds / n_reps, agent_states=side**2)
                out["grids"].append((side, seconds / n_reps))
                continue
        if out["grids"]:
            prev, per_prev = out["grids"][-1]
            predicted = per_prev * (side / prev) ** 4 * n_reps
            if over_budget(f"scale_grid_{side}x{side}", predicted,
                           f"{prev}x{prev}'s {per_prev:.3g} s per repetition x (states ratio)^2"):
                continue
        sg = grid_settings(plan, n_reps, **{"domain.agent_shape": [side, side],
                                             "domain.expert_shape": list(expert_shape),
                                             "domain.goals": _scaled_goals(side, expert_shape)})
        dom_g, build_s = build_grid(sg)
        fn, compile_s = compile_batch(dom_g, sg, n_reps)
        warm = runs > 1
        t = alternate({"batch": fn}, runs, warmup=warm)
        seconds = med(t["batch"])
        b.add(f"scale_grid_{side}x{side}", seconds, runs=runs,
              what=f"grid experiment, agent {side}x{side} ({side**2} states, one-hot K = {side**2}), expert "
                   f"{'x'.join(map(str, expert_shape))}, {n_reps} repetitions",
              note=f"{seconds / n_reps:.3g} s per repetition; build {build_s:.1f} s"
                   + f", compile {compile_s:.1f} s"
                   + ("" if warm else ", no warm-up run"), per_rep=seconds / n_reps, agent_states=side**2)
        out["grids"].append((side, seconds / n_reps))
        del fn, dom_g
    return out
