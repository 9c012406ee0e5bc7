"""Agreement of REIRL and value iteration's stopping rules with a float64 run solved to a tight tolerance.

Runs one part's batch (the grid's Tables I/II, Table III, the link arms' Table IV, the pendulum's REIRL stage) in
one of three variants and saves its per-repetition metrics; ``compare`` counts, per table, the repetitions whose
metrics match the reference's. Used once for docs/convergence.md (not part of the tests: the reference runs take
minutes):

    python scripts/convergence_check.py run grid reference out/grid_reference.npz
    python scripts/convergence_check.py run grid fixed out/grid_fixed.npz
    python scripts/convergence_check.py run grid default out/grid_default.npz
    python scripts/convergence_check.py compare grid out/grid_reference.npz out/grid_fixed.npz out/grid_default.npz

Variants: ``fixed`` = plain proximal gradient for the full reirl.n_iters and value iteration for the full
vi.n_sweeps (a tolerance so small that only the cap or an exact fixed point stops it: the fixed counts);
``default`` = the configured stopping rules; ``reference`` = float64, FISTA to a gradient tolerance of 1e-9
(direction 1e-8, cap 20000; ``reference_3000``: cap 3000) and value iteration to 1e-12 (cap 5000).
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

PARTS = {  # part -> (Hydra overrides, {table: (metrics, kind)}); kind: exact (rounded to 1e-6) or a tolerance
    "grid": ([], {
        "Table I (policy loss)": (("policy_loss_1e-2",), 0.1),
        "Table I (classical policy loss)": (("policy_loss_classic",), 1e-3),
        "Table II (terminal state)": (("terminal_x", "terminal_y"), "exact"),
    }),
    "table3": (["experiment=table3"], {
        "Table III (policy loss)": (("policy_loss_1e-2",), 0.1),
    }),
    "linkarms": (["domain=linkarms"], {
        "Table IV (end points)": (("end1_x", "end1_y", "end2_x", "end2_y", "end3_x", "end3_y"), "exact"),
        "direction share": (("direction_match",), "exact"),
    }),
    "pendulum": (["domain=mc2pendulum"], {
        "REIRL stage (argmax of R_hat)": (("reward_argmax_abs_phi", "reward_argmax_abs_phi_dot"), "exact"),
        "REIRL stage (R_hat upright / hanging)": (("reward_upright", "reward_hanging"), 1e-3),
    }),
}
VARIANTS = {
    "fixed": ["reirl.accelerate=false", "reirl.until_converged=false", "vi.tol=1e-30"],
    "default": [],
    "direction_1e-3": ["reirl.direction_tol=1e-3"],
    "reference": ["experiment.x64=true", "reirl.tol=1e-9", "reirl.direction_tol=1e-8", "reirl.n_iters=20000",
                  "vi.tol=1e-12", "vi.n_sweeps=5000"],
}
# The link arms' 3344-state duals cost ~10x the grid's per iteration: their reference is capped at 3000 iterations.
VARIANTS["reference_3000"] = [v if not v.startswith("reirl.n_iters") else "reirl.n_iters=3000"
                              for v in VARIANTS["reference"]]


def run(part: str, variant: str, out: str) -> None:
    from hydra import compose, initialize_config_dir

    overrides = PARTS[part][0] + VARIANTS[variant] + ["experiment.figures=false"]
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with initialize_config_dir(config_dir=os.path.join(root, "configs"), version_base=None):
        cfg = compose(config_name="config", overrides=overrides)
    import jax

    from jaxal import config, registry
    from jaxal.engine import batch

    s = config.load(cfg)
    if s.experiment.x64:
        jax.config.update("jax_enable_x64", True)
    domain = registry.get(s.domain.name).build(s)
    t = time.perf_counter()
    res = batch.run_batch(domain, s, config.hypers(s, np.float64 if s.experiment.x64 else np.float32))
    wall = time.perf_counter() - t
    print(f"{part} {variant}: compile {res.compile_s:.1f} s, run {res.run_s:.1f} s (wall {wall:.1f} s), "
          f"load {os.getloadavg()[0]:.1f}", flush=True)
    np.savez(out, **{k: np.asarray(v) for k, v in res.metrics.items()})


def matches(ref: dict, other: dict, metrics, kind) -> np.ndarray:
    """[C, M, n_sweep, R] True where every metric of the table agrees with the reference."""
    ok = None
    for m in metrics:
        a, b = np.asarray(ref[m], np.float64), np.asarray(other[m], np.float64)
        same = (np.round(a, 6) == np.round(b, 6)) if kind == "exact" else (np.abs(a - b) <= kind)
        same |= np.isnan(a) & np.isnan(b)
        ok = same if ok is None else ok & same
    return ok


def compare(part: str, ref_path: str, *paths: str) -> None:
    ref = dict(np.load(ref_path))
    others = {os.path.basename(p): dict(np.load(p)) for p in paths}
    for table, (metrics, kind) in PARTS[part][1].items():
        for name, o in others.items():
            ok = matches(ref, o, metrics, kind)
            per_method = ok.reshape(ok.shape[0], ok.shape[1], -1).sum(axis=(0, 2))
            print(f"{part} | {table} | {name}: {int(ok.sum())}/{ok.size} match (per method {per_method.tolist()})")
    for name, o in others.items():
        if "reirl_iters" in o:
            it = o["reirl_iters"]
            print(f"{part} | {name}: REIRL iterations median {np.median(it):g}, max {it.max()}, "
                  f"stop reasons (cap, gradient, direction) {np.bincount(o['reirl_stop_reason'].ravel(), minlength=3)}")
        if "vi_sweeps" in o:
            print(f"{part} | {name}: value-iteration sweeps median {np.median(o['vi_sweeps']):g}")


if __name__ == "__main__":
    cmd, part, *rest = sys.argv[1:]
    run(part, *rest) if cmd == "run" else compare(part, *rest)
