"""How well the coupling finds the pendulum's counterparts of mountain-car states (docs/alignment.md, "On the
other domains").

Sec. IV-C's pairs are one expert demonstration and one exploration trajectory read at the same normalised times;
a state's counterpart is the other trajectory's state at the same normalised time. For each trial of the
domain's settings (its repetition keys) and n_c anchors (the first n_c of the trial's 100 corresponding points,
in their random order), two coupling problems whose truth is known:

* ``pairs``: the trial's own 100 corresponding points, both sides as unpaired sets (the correspondence hidden);
  measured on the 100 - n_c that are not anchors;
* ``draws``: the domain's unpaired samples (``mc2pendulum.unpaired_draws``: another demonstration and another
  exploration trajectory, each read at its own m uniform times); the truth of x_u(tau) is the unpaired
  trajectory's pendulum state at the same tau.

Each coupling is the engine's (``coupling.couple``, the alignment section's defaults) on the raw features, as
``Proposed (OT)`` runs it, and on features z-scored per dimension (the units LSCDE fits in on this domain,
``lscde.standardize: true``). Printed per n_c (means over trials): the barycentric projection's distance from the
truth in z-scored pendulum units, the normalised-time error of each row's argmax, and, for comparison, the same
distance for LSCDE's conditional mean m(x) fitted on the n_c pairs alone (and on all 100 for ``draws``) and for
the mean of y; plus the couplings' convergence and the time of one coupling.

    python scripts/ot_pendulum.py --seed 0 --trials 20
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxal import config, rules
from jaxal.core import alignment_config, coupling, mapping, pipeline
from jaxal.core.keys import repetition_keys, repetition_subkeys
from jaxal.domains import mc2pendulum
from jaxal.domains.mc2pendulum.pairs import corresponding_points, interpolate_at, pair_trajectories, unpaired_draws

N_ANCHORS = (3, 5, 10)


def zscore(v: jax.Array, ref: jax.Array) -> jax.Array:
    """v in the units of ``ref``'s per-dimension mean and sd (LSCDE's standardisation)."""
    return (v - ref.mean(0)) / jnp.where(ref.std(0) > 0, ref.std(0), 1.0)


def measure(s: config.Settings, n_trials: int, m: int) -> dict:
    dom = mc2pendulum.build(s)
    p, d = dom.params, s.domain
    explore = (d.explore_candidates, d.explore_max_steps, d.explore_select, d.explore_policy)
    k = d.n_paired
    n_c_max = max(N_ANCHORS)
    hyper_c = coupling.CouplingHyper(jnp.float32(s.alignment.epsilon), jnp.float32(s.alignment.fused_penalty))
    static_c = alignment_config.coupling_static(s.alignment)
    hyper_l = jax.tree.map(jnp.asarray, config.hypers(s).lscde)
    static_l = rules.static_part(s.lscde)

    def quality(plan, y_u, y_true, tau_x, tau_y, rows, y_ref):
        """Mean over ``rows`` of |y_bar - truth| (z-scored by y_ref) and of the argmax's normalised-time error."""
        mass = plan.sum(1)
        y_bar = plan @ y_u / jnp.where(mass > 0, mass, 1.0)[:, None]
        dist = jnp.linalg.norm(zscore(y_bar, y_ref) - zscore(y_true, y_ref), axis=1)
        terr = jnp.abs(tau_y[jnp.argmax(plan, axis=1)] - tau_x)
        w = rows / rows.sum()
        return jnp.sum(w * dist), jnp.sum(w * terr)

    def lscde_dist(key, x_c, y_c, weight, x, y_true, rows, y_ref):
        maps = pipeline.fit_mappings(key, x_c, y_c, weight, hyper_l, static_l, linear=False)
        pred, _ = jax.vmap(lambda v: mapping.lscde_conditional_mean(maps.shared, v))(x)
        w = rows / rows.sum()
        return jnp.sum(w * jnp.linalg.norm(zscore(pred, y_ref) - zscore(y_true, y_ref), axis=1))

    @jax.jit
    def one(key, n_c):
        sub = repetition_subkeys(key)
        expert, agent = pair_trajectories(p, sub.pairs, *explore)
        xs, ys = corresponding_points(expert, agent, k)  # in time order: tau_j = j / (k - 1)
        tau = jnp.linspace(0.0, 1.0, k)
        order = jax.random.permutation(jax.random.split(sub.pairs, 3)[2], jnp.arange(k, dtype=jnp.int32))
        x_c, y_c = xs[order[:n_c_max]], ys[order[:n_c_max]]
        anchor = (jnp.arange(n_c_max) < n_c).astype(xs.dtype)
        is_anchor = jnp.zeros(k).at[order[:n_c_max]].max(anchor)
        k_x, k_y = (jax.random.fold_in(key, t) for t in coupling.UNPAIRED_TAGS)
        x_u, y_u, tau_x, tau_y, _, agent_u = unpaired_draws(p, k_x, k_y, m, *explore)
        y_true = interpolate_at(agent_u.features, agent_u.last, tau_x)
        ones_k, ones_m = jnp.ones(k), jnp.ones(m)
        out = {}
        for units in ("raw", "z"):
            def f(v, ref, units=units):
                return v if units == "raw" else zscore(v, ref)

            cp_a = coupling.couple(f(xs, xs), f(ys, ys), ones_k, ones_k, f(x_c, xs), f(y_c, ys), anchor, hyper_c,
                                   static_c)
            cp_b = coupling.couple(f(x_u, x_u), f(y_u, y_u), ones_m, ones_m, f(x_c, x_u), f(y_c, y_u), anchor,
                                   hyper_c, static_c)
            out[f"pairs_{units}"] = (*quality(cp_a.plan, ys, ys, tau, tau, 1.0 - is_anchor, ys), cp_a.converged)
            out[f"draws_{units}"] = (*quality(cp_b.plan, y_u, y_true, tau_x, tau_y, ones_m, y_true),
                                     cp_b.converged)
        out["lscde_nc_pairs"] = lscde_dist(sub.centres, x_c, y_c, anchor, xs, ys, 1.0 - is_anchor, ys)
        out["lscde_nc_draws"] = lscde_dist(sub.centres, x_c, y_c, anchor, x_u, y_true, ones_m, y_true)
        out["lscde_all_draws"] = lscde_dist(sub.centres, xs[order], ys[order], ones_k, x_u, y_true, ones_m, y_true)
        out["mean_y_pairs"] = jnp.mean(jnp.linalg.norm(zscore(ys, ys), axis=1))
        out["mean_y_draws"] = jnp.mean(jnp.linalg.norm(zscore(y_true, y_true), axis=1))
        return out

    keys = repetition_keys(s.experiment.seed, n_trials)
    rows = {}
    for n_c in N_ANCHORS:
        res = [jax.tree.map(np.asarray, one(keys[r], n_c)) for r in range(n_trials)]
        rows[n_c] = jax.tree.map(lambda *v: np.stack(v), *res)

    # The cost of one coupling at the pairs' size and at the unpaired samples' size (raw features, 10 anchors).
    sub = repetition_subkeys(keys[0])
    x_c, y_c = dom.paired_samples(p, sub.pairs, k)
    x_u, y_u = dom.unpaired_samples(p, *(jax.random.fold_in(keys[0], t) for t in coupling.UNPAIRED_TAGS), m)
    cost = {}
    for name, (xa, ya) in {"100x100": (x_c, y_c), f"{m}x{m}": (x_u, y_u)}.items():
        fn = jax.jit(lambda a, b: coupling.couple(a, b, jnp.ones(a.shape[0]), jnp.ones(b.shape[0]), x_c[:10],
                                                  y_c[:10], jnp.ones(10), hyper_c, static_c))
        jax.block_until_ready(fn(xa, ya))
        times = []
        for _ in range(3):
            t = time.perf_counter()
            out = jax.block_until_ready(fn(xa, ya))
            times.append(time.perf_counter() - t)
        cost[name] = {"median_s": float(np.median(times)), "outer_iters": int(out.n_iters)}
    return {"rows": rows, "cost": cost}


def settings(seed: int, n_trials: int) -> config.Settings:
    """The domain's own configuration (configs/domain/mc2pendulum.yaml, as the CLI composes it) with a coupling."""
    from hydra import compose, initialize_config_dir
    from omegaconf import open_dict

    from jaxal import cli

    overrides = ["domain=mc2pendulum", "alignment.kind=fgw", f"experiment.seed={seed}", f"experiment.n_reps={n_trials}"]
    with initialize_config_dir(config_dir=cli.CONFIG_DIR, job_name="jaxal", version_base="1.3"):
        cfg = compose(config_name="config", overrides=overrides, return_hydra_config=False)
    with open_dict(cfg):
        cfg.pop("hydra", None)
    return config.load(cfg)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--m", type=int, default=500, help="unpaired samples per space (the draws problem)")
    args = ap.parse_args()
    s = settings(args.seed, args.trials)
    t0 = time.perf_counter()
    out = measure(s, args.trials, args.m)
    print(f"seed {args.seed}, {args.trials} trials, m = {args.m}; z-scored pendulum units; "
          f"{time.perf_counter() - t0:.0f} s")
    print("| n_c | set | coupling units | mean \\|y_bar - truth\\| | argmax time error | converged | "
          "LSCDE m(x), n_c pairs | LSCDE m(x), 100 pairs | mean of y |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n_c, r in out["rows"].items():
        for which in ("pairs", "draws"):
            for units in ("raw", "z"):
                dist, terr, conv = r[f"{which}_{units}"]
                all100 = f"{r['lscde_all_draws'].mean():.2f}" if which == "draws" else ""
                print(f"| {n_c} | {which} | {units} | {dist.mean():.2f} (median {np.median(dist):.2f}) | "
                      f"{terr.mean():.3f} | {int(conv.sum())}/{conv.size} | {r[f'lscde_nc_{which}'].mean():.2f} | "
                      f"{all100} | {r[f'mean_y_{which}'].mean():.2f} |")
    print("cost of one coupling (jitted, median of 3, 10 anchors):", json.dumps(out["cost"]))


if __name__ == "__main__":
    main()
