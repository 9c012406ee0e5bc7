"""A float64 run (experiment.x64=true) draws the random numbers of a float32 run, so the two see the same data and
differ only by rounding (docs/reproduction.md "Determinism, precision, interruption"): the arms and the pendulum."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxal import config
from jaxal.domains import linkarms
from jaxal.domains import mc2pendulum as mp


def _both(fn):
    out32 = jax.tree.map(np.asarray, fn())
    with jax.enable_x64(True):
        out64 = jax.tree.map(np.asarray, fn())
    return out32, out64


def test_precision_draws__pendulum_torques_starts_and_noise():
    key = jax.random.key(11)

    def draws():
        p = mp.build_params()
        obs = mp.reirl_samples(p, key, 50, 3, "uniform")
        demos = mp.expert_demos(p, key, 0, 20, 2)
        return obs[:, 0], obs[:, 1], demos[:, 0], mp.gaussian_torques(p.explore_sigma, p.explore_corr, key, 30)

    (s32, n32, d32, g32), (s64, n64, d64, g64) = _both(draws)
    assert s64.dtype == np.float64 and s32.dtype == np.float32
    # Features of the drawn states and torques: the same draws up to float32 rounding of what is computed from
    # them (with float64 draws the two runs' numbers would be unrelated, differences of order 1).
    for a, b in ((s32, s64), (d32, d64), (g32, g64), (n32, n64)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    u32, u64 = _both(lambda: mp._uniform(key, (100,), -2.0, 2.0))
    np.testing.assert_array_equal(u32, u64.astype(np.float32))
    assert u64.dtype == np.float64


def test_precision_draws__arms_starts():
    s = config.load({"domain": {"name": "linkarms"}, "experiment": {"n_reps": 1}, "reirl": {"n_samples": 40}})
    key = jax.random.key(5)

    def draws():
        dom = linkarms.build(s)
        return dom.reirl_samples(dom.params, key)[:, 0], dom.paired_samples(dom.params, key, 48)

    (st32, (x32, y32)), (st64, (x64, y64)) = _both(draws)
    np.testing.assert_array_equal(st32, st64)
    np.testing.assert_allclose(x32, x64, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(y32, y64, rtol=1e-6, atol=1e-6)
    assert jnp.asarray(st64).dtype == jnp.int32
