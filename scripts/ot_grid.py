"""Proposed with few paired samples plus unpaired samples coupled by optimal transport, on the grid (docs/alignment.md).

The grid world of sec. IV-A at the goal of Table III, (12,12,12): for each cell (n_paired, n_unpaired) and each
repetition, the paired samples are the domain's own (``paired_samples``, the first n_paired of one draw, nested as
in Table III's sweep); the unpaired samples are drawn independently, n_unpaired expert states and n_unpaired
learner states uniformly (with replacement) with keys of their own, so no unpaired expert sample knows its
counterpart. The coupling (``jaxal.core.coupling``) turns them into weighted pairs, LSCDE is fitted on those and
the real pairs, and eq. 7, REIRL and value iteration run as for ``Proposed``. Printed: per cell the median and
mean policy loss L [1e-2] over the repetitions (the domain's metric), the couplings that did not converge, and
how well the coupling matched each unpaired expert sample to its true counterpart's coordinates.

    python scripts/ot_grid.py --seed 0 --reps 20                     # the evaluation
    python scripts/ot_grid.py --seed 123 --reps 5 --pairs barycentric   # choosing settings (another seed)
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxal import config, rules
from jaxal.core import coupling, features, lscde, pipeline
from jaxal.core.keys import repetition_keys, repetition_subkeys
from jaxal.domains import grid3d2d

CELLS = ((3, 0), (10, 0), (100, 0), (0, 500), (3, 500), (10, 500))
UNPAIRED_KEYS = (101, 102)  # fold_in tags of the unpaired expert and learner draws (the other keys are Table III's)


def settings(n_reps: int) -> config.Settings:
    return config.load({"domain": {"name": "grid3d2d", "goals": [[12, 12, 12]]},
                        "experiment": {"methods": ["Proposed"], "n_reps": n_reps, "figures": False}})


def make_cell(dom, s: config.Settings, n_c_max: int, m: int, pairs: str, k: int, static: coupling.CouplingStatic):
    """One repetition of one cell: key, n_c, n_u (traced) -> metrics, so every cell shares one compile."""
    feats = features.Features.of(dom.feature_kind, dom.feature_map)
    lscde_static = lscde.LSCDEStatic(n_folds=s.lscde.n_folds, standardize=False, score=s.lscde.score)
    reirl_static = rules.static_part(s.reirl)
    n_rows = m * (k if pairs == "top_k" else 1)
    n = n_c_max + n_rows
    n_kernels = min(s.lscde.n_kernels, n)
    p = dom.params

    def one(key, n_c, n_u, dyn, hyper: coupling.CouplingHyper):
        k_pairs, k_centres, k_samples, k_demos, _ = repetition_subkeys(key)
        x_c, y_c = dom.paired_samples(p, k_pairs, n_c_max)
        pair_w = (jnp.arange(n_c_max) < n_c).astype(x_c.dtype)
        k_x, k_y = (jax.random.fold_in(key, t) for t in UNPAIRED_KEYS)
        x_u = p.expert.state_features[jax.random.randint(k_x, (m,), 0, p.expert.state_features.shape[0], jnp.int32)]
        y_u = p.agent.state_features[jax.random.randint(k_y, (m,), 0, p.agent.state_features.shape[0], jnp.int32)]
        u_w = (jnp.arange(m) < n_u).astype(x_c.dtype)
        cp = coupling.couple(x_u, y_u, u_w, u_w, x_c, y_c, pair_w, hyper, static)
        ot = (coupling.top_k_pairs(x_u, y_u, cp.plan, k) if pairs == "top_k"
              else coupling.barycentric_pairs(x_u, y_u, cp.plan))
        data = coupling.lscde_data(k_centres, x_c, y_c, pair_w, ot, lscde_static.n_folds, n_kernels)
        maps = pipeline.fit_prepared(data, dyn.lscde, lscde_static,
                                     linear=False)
        F = dom.trajectory_features(p, dom.reirl_samples(p, k_samples), dyn.reirl.gamma)
        x_demo = dom.expert_demos(p, k_demos, 0)
        f_hat, _ = pipeline.method_feature_expectation("Proposed", maps, feats, x_demo, dyn.reirl.gamma,
                                                        pipeline.Baselines(None, None))
        res = pipeline.estimate_reward(f_hat, F, dyn.reirl, reirl_static)
        out = dom.evaluate(p, 0, res.theta, res.theta_half, dyn.reirl.gamma)
        # How the coupling matched: each row's heaviest learner sample against its true counterpart (the first
        # two expert coordinates), and the barycentric projection's error and its correlation with each axis.
        row_mass = jnp.sum(cp.plan, axis=1)
        y_bar = cp.plan @ y_u / jnp.where(row_mass > 0, row_mass, 1.0)[:, None]
        truth = x_u[:, : y_u.shape[1]]
        exact = jnp.all(y_u[jnp.argmax(cp.plan, axis=1)] == truth, axis=1)
        err = jnp.mean(jnp.abs(y_bar - truth), axis=1)
        valid = u_w > 0
        nv = jnp.maximum(jnp.sum(valid), 1)

        def corr(a, b):
            a, b = a - jnp.sum(a * valid) / nv, b - jnp.sum(b * valid) / nv
            return jnp.sum(a * b * valid) / jnp.sqrt(jnp.sum(a * a * valid) * jnp.sum(b * b * valid) + 1e-30)

        axes = jnp.array([[corr(x_u[:, i], y_bar[:, j]) for j in range(y_u.shape[1])] for i in range(x_u.shape[1])])
        return {"loss": out["policy_loss_1e-2"], "converged": cp.converged, "gw_iters": cp.n_iters,
                "exact": jnp.sum(exact * valid) / nv, "bary_err": jnp.sum(err * valid) / nv, "axis_corr": axes,
                "sigma": maps.shared.model.sigma}

    return one


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--pairs", choices=("barycentric", "top_k"), default="barycentric")
    ap.add_argument("--k", type=int, default=1, help="pairs per unpaired expert sample (--pairs top_k)")
    ap.add_argument("--epsilon", type=float, default=0.003)
    ap.add_argument("--alpha", type=float, default=1.0, help="the anchor term's weight (fused_penalty)")
    ap.add_argument("--kind", choices=coupling.KINDS, default="fgw")
    ap.add_argument("--cells", default=None, help="e.g. '10:500,3:500' (default: all of CELLS)")
    ap.add_argument("--json", default=None, help="write the per-repetition results here")
    args = ap.parse_args(argv)
    cells = CELLS if args.cells is None else tuple(tuple(int(v) for v in c.split(":")) for c in args.cells.split(","))
    s = settings(args.reps)
    dom = grid3d2d.build(s)
    dyn = jax.tree.map(jnp.asarray, config.hypers(s))
    static = coupling.CouplingStatic(kind=args.kind)
    hyper = coupling.CouplingHyper(jnp.float32(args.epsilon), jnp.float32(args.alpha))
    n_c_max, m = max(c for c, _ in cells), max(max(u for _, u in cells), 1)
    one = jax.jit(make_cell(dom, s, n_c_max, m, args.pairs, args.k, static))
    keys = repetition_keys(args.seed, args.reps)
    print(f"grid3d2d goal (12,12,12), seed {args.seed}, {args.reps} reps, pairs={args.pairs} k={args.k} "
          f"kind={args.kind} epsilon={args.epsilon} alpha={args.alpha}", flush=True)
    results = {}
    for n_c, n_u in cells:
        t0 = time.perf_counter()
        rows = [jax.device_get(one(key, n_c, n_u, dyn, hyper)) for key in keys]
        r = {name: np.stack([row[name] for row in rows]) for name in rows[0]}
        results[f"{n_c}:{n_u}"] = {name: v.tolist() for name, v in r.items()}
        line = (f"n_paired={n_c:3d} n_unpaired={n_u:3d}: loss median {np.median(r['loss']):.2f} mean "
                f"{np.mean(r['loss']):.2f} sd {np.std(r['loss'], ddof=1):.2f}")
        if n_u:
            line += (f" | not converged {int(np.sum(~r['converged']))}/{args.reps}, gw iters median "
                     f"{np.median(r['gw_iters']):.0f}, argmax exact {np.median(r['exact']):.2f}, "
                     f"|y_bar - truth| {np.median(r['bary_err']):.2f}")
        print(line + f" ({time.perf_counter() - t0:.0f} s)", flush=True)
        if n_u and n_c == 0:
            # Which expert axis each learner axis follows, with its sign, per repetition.
            ax = r["axis_corr"]  # [R, dx, dy]
            maps = [" ".join(f"{'+-'[int(ax[i, np.argmax(np.abs(ax[i, :, j])), j] < 0)]}"
                             f"{'xyz'[np.argmax(np.abs(ax[i, :, j]))]}" for j in range(ax.shape[2]))
                    for i in range(ax.shape[0])]
            print("  learner (x y) <- expert axes per repetition: " + ", ".join(maps))
            print("  losses: " + " ".join(f"{v:.1f}" for v in r["loss"]))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "results": results}, fh)
    return 0


if __name__ == "__main__":
    sys.exit(main())
