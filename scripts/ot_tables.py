"""The Proposed vs Proposed (OT) tables of docs/alignment.md ("On the other domains"), read from runs' results.json.

``arms RUN``: a run of ``python -m jaxal domain=linkarms experiment=table4_ot``; per sweep point (n_paired,
n_unpaired) and method, over the repetitions:

* condition a (true agent goal: the straight-up arm, tip at (0, 3)): the share of repetitions whose rollout ends
  at the goal (``goal_reached``), and the tip's distance from (0, 3): mean, median, sd;
* condition b (no agent truth): the share whose tip points within half a bin of the expert's (``direction_match``)
  and the direction error [deg]: mean, median, sd;
* the couplings that did not converge (results.json ``lscde.coupling_converged``).

    python scripts/ot_tables.py <run folder>
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

GOAL_TIP = np.array([0.0, 3.0])


def stats(v: np.ndarray) -> str:
    return f"{v.mean():.2f} | {np.median(v):.2f} | {v.std(ddof=1) if v.size > 1 else 0.0:.2f}"


def arms(run: str) -> None:
    with open(os.path.join(run, "results.json")) as fh:
        r = json.load(fh)
    points = list(zip(r["sweep"]["n_paired"], r["sweep"]["n_unpaired"], strict=True))
    conv = np.asarray(r["lscde"]["coupling_converged"], bool)  # [n_sweep, R]
    pr = r["per_repetition"]
    n_reps = r["batch_shape"][-1]
    print(f"{r['domain']} {r['experiment']}: seed {r['settings']['experiment']['seed']}, {n_reps} repetitions")
    print("| n_paired | n_unpaired | method | a: goal reached | a: tip distance mean | median | sd | "
          "b: direction match | b: error [deg] mean | median | sd | couplings not converged |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for i, (n, m) in sorted(enumerate(points), key=lambda t: (t[1][0], t[1][1])):
        for method in r["methods"]:
            if (method == "Proposed") != (m == 0):
                continue  # Proposed ignores the unpaired samples, and without them Proposed (OT) is Proposed
            a = pr[f"a n_paired={n} n_unpaired={m}"][method]
            b = pr[f"b n_paired={n} n_unpaired={m}"][method]
            tip = np.hypot(np.asarray(a["end3_x"]) - GOAL_TIP[0], np.asarray(a["end3_y"]) - GOAL_TIP[1])
            not_conv = f"{int(np.sum(~conv[i]))}/{n_reps}" if method == "Proposed (OT)" and m > 0 else ""
            print(f"| {n} | {m} | {method} | {np.mean(a['goal_reached']):.2f} | {stats(tip)} | "
                  f"{np.mean(b['direction_match']):.2f} | {stats(np.asarray(b['direction_error_deg']))} | {not_conv} |")


def pendulum(runs: list[str]) -> None:
    print("| n_paired | n_unpaired | method | mean steps: mean | median | sd | first MA < 200: mean | median | sd "
          "| n below | greedy success (hanging) | greedy success (16 starts) | couplings not converged | seed |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    rows = {}  # (n_paired, n_unpaired, method) -> row: Proposed's, the same in every run at its n_paired, once
    for run in runs:
        with open(os.path.join(run, "results.json")) as fh:
            r = json.load(fh)
        st = r["settings"]
        n, m = st["domain"]["n_paired"], st["alignment"]["n_unpaired"]
        conv = np.asarray(r["lscde"]["coupling_converged"], bool)
        for method in r["methods"]:
            t = r["per_repetition"]["swing-up"][method]
            first = np.array([np.nan if v is None else v for v in t["first_below_episode"]], float)
            below = first[np.isfinite(first)]
            first_s = (f"{below.mean():.0f} | {np.median(np.where(np.isfinite(first), first, 1000.0)):.0f} | "
                       f"{below.std(ddof=1) if below.size > 1 else 0.0:.0f}") if below.size else " | | "
            coupled = method == "Proposed (OT)"
            not_conv = f"{int(np.sum(~conv))}/{conv.size}" if coupled else ""
            rows[(n, m if coupled else 0, method)] = (
                f"| {n} | {m if coupled else 0} | {method} | {stats(np.asarray(t['mean_steps']))} | {first_s} | "
                f"{below.size}/{first.size} | {np.mean(t['success_share']):.2f} | "
                f"{np.mean(t['starts_success_share']):.2f} | {not_conv} | {st['experiment']['seed']} |")
    for key in sorted(rows):
        print(rows[key])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("domain", choices=("arms", "pendulum"))
    ap.add_argument("runs", nargs="+")
    args = ap.parse_args()
    if args.domain == "arms":
        for run in args.runs:
            arms(run)
    else:
        pendulum(args.runs)


if __name__ == "__main__":
    main()
