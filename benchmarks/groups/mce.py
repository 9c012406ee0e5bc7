"""MCE IRL (docs/design.md 3.7): one instance, and one repetition's instances against REIRL on the same f_hat."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.harness import Bench, alternate, med
from benchmarks.problems import PAPER_GOALS, REIRL_METHODS, grid_reirl_instances
from jaxal import rules
from jaxal.core import mce, mdp, reirl, tabular


def bench_mce(b: Bench) -> None:
    """Rows ``mce_instance`` and ``mce_batch_vs_reirl`` (the grid's 15 x 15 agent MDP)."""
    plan = b.plan
    s, F64, f64 = grid_reirl_instances(b)
    f32, F32 = jnp.asarray(f64, jnp.float32), jnp.asarray(F64, jnp.float32)
    ns, _, _ = mdp.grid_next_state(tuple(s.domain.agent_shape))
    model = mce.TabularModel(tabular.deterministic(ns), None)
    H, gamma = s.domain.horizon, jnp.float32(s.reirl.gamma)
    hyper = mce.MCEHyper(jnp.float32(s.reirl.epsilon), jnp.float32(s.irl.mce_learning_rate))
    static = rules.static_part(s.irl, horizon=H)
    reirl_static = rules.static_part(s.reirl)
    reirl_hyper = reirl.REIRLHyper(jnp.float32(s.reirl.epsilon), jnp.float32(s.reirl.step_size))

    def one_mce(f):
        return mce.mce_irl(f, model, gamma, hyper, static)

    single = jax.jit(one_mce).lower(f32[0]).compile()
    batch = jax.jit(jax.vmap(one_mce)).lower(f32).compile()
    reirl_batch = jax.jit(jax.vmap(lambda f: reirl.reirl(f, F32, reirl_hyper, reirl_static))).lower(f32).compile()
    t = alternate({"one": lambda: single(f32[0]), "mce": lambda: batch(f32), "reirl": lambda: reirl_batch(f32)},
                  plan.runs)
    r1, rm, rr = single(f32[0]), batch(f32), reirl_batch(f32)
    it1 = int(r1.n_iters)
    b.add("mce_instance", med(t["one"]), runs=plan.runs,
          what=f"MCE IRL, one instance (Proposed, goal {PAPER_GOALS[0]}): {ns.shape[0]} states, {ns.shape[1]} actions, "
               f"H = {H}, until converged ({s.irl.mce_optimizer}, l1 eps = {s.reirl.epsilon:g})",
          note=f"{it1} iterations, {1e3 * med(t['one']) / max(it1, 1):.3g} ms per iteration",
          iters=it1)
    agree = int(np.sum(np.argmax(np.asarray(rm.theta), 1) == np.argmax(np.asarray(rr.theta), 1)))
    b.add("mce_batch_vs_reirl", med(t["mce"]), "REIRL (jaxal) on the same f_hat, vmapped", med(t["reirl"]),
          runs=plan.runs,
          what=f"the reward stage of one grid repetition: {len(f64)} instances (3 goals x "
               f"{', '.join(REIRL_METHODS)}), MCE against the model, REIRL against {F32.shape[0]} sampled "
               "trajectories; each until converged",
          note=f"MCE iterations {np.asarray(rm.n_iters).tolist()} (stopped by {_reasons(rm.stop_reason)}), REIRL "
               f"{np.asarray(rr.n_iters).tolist()} ({_reasons(rr.stop_reason)}); argmax R_hat equal in "
               f"{agree}/{len(f64)}", mce_iters=np.asarray(rm.n_iters).tolist(),
          reirl_iters=np.asarray(rr.n_iters).tolist())


def _reasons(stop_reason) -> dict:
    why = np.asarray(stop_reason).ravel()
    return {n: int(np.sum(why == i)) for i, n in enumerate(reirl.STOP_REASONS) if np.any(why == i)}
