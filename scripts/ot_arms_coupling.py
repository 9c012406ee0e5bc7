"""How often the coupling pairs a link-arms posture with its Fig. 3 counterpart (docs/alignment.md, "On the other
domains").

The arms' unpaired samples (``linkarms.unpaired_samples``) are Fig. 3's postures drawn per space, so each one's
true counterpart is known: the other side of its pair. For each repetition key of the run (seed, repetitions as
``experiment=table4_ot``) and n_c anchors (the first n_c of the repetition's paired samples), the engine's coupling
(``coupling.couple`` with the alignment section's defaults) of m unpaired samples per space; printed per n_c, means
over repetitions: the share of the plan's mass on true counterparts, the share of rows whose argmax is one, and
the share of the top-3 pairs' weight (what LSCDE is given) on true counterparts; and the couplings that did not
converge.

    python scripts/ot_arms_coupling.py --seed 0 --reps 10 --m 500
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from jaxal import config
from jaxal.core import alignment_config, coupling
from jaxal.core.keys import repetition_keys, repetition_subkeys
from jaxal.domains import linkarms

N_ANCHORS = (3, 5, 10, 48)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--m", type=int, default=500)
    args = ap.parse_args()
    s = config.load({"domain": {"name": "linkarms"}, "alignment": {"kind": "fgw"},
                     "experiment": {"methods": ["Proposed", "Proposed (OT)"], "n_reps": args.reps}})
    dom = linkarms.build(s)
    p = dom.params
    hyper = coupling.CouplingHyper(jnp.float32(s.alignment.epsilon), jnp.float32(s.alignment.fused_penalty))
    static = alignment_config.coupling_static(s.alignment)
    n_max, m, k = max(N_ANCHORS), args.m, s.alignment.top_k

    def pair_index(feats, table):
        return jnp.argmax(jnp.all(feats[:, None, :] == table[None, :, :], axis=-1), axis=1)

    @jax.jit
    def one(key, n_c):
        x_c, y_c = dom.paired_samples(p, repetition_subkeys(key).pairs, n_max)
        anchor = (jnp.arange(n_max) < n_c).astype(x_c.dtype)
        k_x, k_y = (jax.random.fold_in(key, t) for t in coupling.UNPAIRED_TAGS)
        x_u, y_u = dom.unpaired_samples(p, k_x, k_y, m)
        w = jnp.ones(m)
        cp = coupling.couple(x_u, y_u, w, w, x_c, y_c, anchor, hyper, static)
        true = pair_index(x_u, p.pair_x)[:, None] == pair_index(y_u, p.pair_y)[None, :]  # [m, m]
        plan = cp.plan / jnp.sum(cp.plan)
        mass, idx = jax.lax.top_k(cp.plan, k)
        top_true = jnp.take_along_axis(true, idx, axis=1)
        return (jnp.sum(plan * true), jnp.mean(jnp.take_along_axis(true, jnp.argmax(cp.plan, 1)[:, None], 1)),
                jnp.sum(mass * top_true) / jnp.sum(mass), cp.converged)

    keys = repetition_keys(args.seed, args.reps)
    print(f"linkarms, seed {args.seed}, {args.reps} repetitions, m = {m} unpaired postures per space")
    print("| n_c | mass on true counterparts | argmax true | top-3 weight on true | converged |")
    print("|---|---|---|---|---|")
    for n_c in N_ANCHORS:
        rows = np.array([[float(v) for v in one(keys[r], n_c)] for r in range(args.reps)])
        print(f"| {n_c} | {rows[:, 0].mean():.2f} | {rows[:, 1].mean():.2f} | {rows[:, 2].mean():.2f} | "
              f"{int(rows[:, 3].sum())}/{args.reps} |")


if __name__ == "__main__":
    main()
