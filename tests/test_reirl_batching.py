"""REIRL's vmap batching rule (shared-F folding, lax.map over feature matrices) equals the plain vmap, with every
instance stopping at its own iteration."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal.core import mdp, reirl


def _problem(dtype):
    key = jax.random.key(3)
    nxt, _, _ = mdp.grid_next_state((5, 5))
    nxt = jnp.asarray(nxt)

    def sample(k):
        starts = jax.random.randint(k, (60,), 0, 25)
        return mdp.sample_trajectories(k, nxt, jnp.ones(nxt.shape, bool), starts, 8)

    trajs = jax.vmap(sample)(jax.random.split(key, 3))  # [R, N, H]
    Fs = jax.vmap(lambda t: mdp.discounted_visit_counts(t, 25, jnp.asarray(0.9, dtype)).astype(dtype))(trajs)
    inside = Fs[:, :10].mean(axis=1)  # bounded duals
    outside = jnp.zeros_like(inside).at[:, 7].set(5.0)  # unbounded duals
    f = jnp.stack([jnp.stack([inside, outside], axis=1)] * 2, axis=1)  # [R, C=2, M=2, K]
    discount = jnp.broadcast_to(jnp.asarray(0.9, dtype) ** jnp.arange(8, dtype=dtype), (3, 8))
    return Fs, f, reirl.VisitCounts(trajs, discount)


@pytest.mark.parametrize("layout", ["fold", "map", "fold_inner", "auto"])
@pytest.mark.parametrize("visit_counts", [False, True])
def test_reirl_batching__rule_equals_plain_vmap_in_float64(visit_counts, layout):
    static = reirl.REIRLStatic(400, 12, batch_layout=layout)
    with jax.enable_x64(True):
        Fs, f, counts = _problem(jnp.float64)
        if visit_counts:
            Fs = counts

        def rule(F, f_r):
            return jax.vmap(jax.vmap(lambda fi: reirl.reirl(fi, F, reirl.REIRLHyper(0.05, 1.0), static)))(f_r)

        def plain(F, f_r):
            return jax.vmap(jax.vmap(lambda fi: reirl._reirl_single(fi, F, 0.05, 1.0, 400, 12)))(f_r)

        ours = jax.jit(jax.vmap(rule))(Fs, f)
        theirs = jax.jit(jax.vmap(plain))(Fs, f)
        # the instances stop at different iterations, for both reasons: each keeps its own stopping point
        assert len(np.unique(np.asarray(ours.n_iters))) > 2
        assert {reirl.STOP_GRADIENT, reirl.STOP_DIRECTION} <= set(np.asarray(ours.stop_reason).ravel().tolist())
        for a, b in zip(ours, theirs, strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-10)
        F1 = jax.tree.map(lambda a: a[1], Fs)
        single = reirl.reirl(f[1, 0, 1], F1, reirl.REIRLHyper(0.05, 1.0), static)
        np.testing.assert_allclose(single.theta, ours.theta[1, 0, 1], rtol=1e-10, atol=1e-10)


def test_reirl_batching__swept_epsilon_falls_back_to_plain_vmap():
    with jax.enable_x64(True):
        Fs, f, _ = _problem(jnp.float64)
        eps = jnp.asarray([0.01, 0.1, 1.0])
        ours = jax.vmap(lambda e: reirl.reirl(f[0, 0, 0], Fs[0], reirl.REIRLHyper(e, 1.0),
                                              reirl.REIRLStatic(50, 12)))(eps)
        for i, e in enumerate(eps):
            one = reirl._reirl_single(f[0, 0, 0], Fs[0], e, 1.0, 50, 12)
            np.testing.assert_allclose(ours.theta[i], one.theta, rtol=1e-10, atol=1e-10)
