"""Proposed (OT) on mountain car -> pendulum (docs/alignment.md, "On the other domains"): the domain's unpaired
samples (``mc2pendulum.unpaired_samples``) and the rules of a coupled run; no batch (its compile is long)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal import config
from jaxal.domains import mc2pendulum as mp

PARAMS = mp.build_params()
M = 300


@pytest.fixture(scope="module")
def draws():
    k_x, k_y = jax.random.split(jax.random.key(5))
    fn = jax.jit(mp.unpaired_draws, static_argnums=3)
    return k_x, k_y, jax.tree.map(np.asarray, fn(PARAMS, k_x, k_y, M))


def _interp(traj: np.ndarray, last: int, tau: np.ndarray) -> np.ndarray:
    """float64 NumPy reference: the trajectory's states at normalised times tau (t / last), linearly."""
    times = np.arange(last + 1) / last
    return np.stack([np.interp(tau, times, traj[: last + 1, d].astype(np.float64)) for d in range(2)], axis=-1)


def test_mc2pendulum_ot__unpaired_samples_lie_on_their_own_trajectories(draws):
    _, _, (x_u, y_u, tau_x, tau_y, expert, agent) = draws
    assert x_u.shape == y_u.shape == (M, 2) and tau_x.shape == tau_y.shape == (M,)
    assert np.all((tau_x >= 0) & (tau_x < 1)) and np.all((tau_y >= 0) & (tau_y < 1))
    # Uniform times, drawn apart: spread over [0, 1) and not in step.
    assert abs(tau_x.mean() - 0.5) < 0.1 and abs(tau_y.mean() - 0.5) < 0.1
    assert abs(np.corrcoef(tau_x, tau_y)[0, 1]) < 0.2
    assert bool(expert.reached) and bool(agent.reached)
    np.testing.assert_allclose(x_u, _interp(expert.features, int(expert.last), tau_x), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(y_u, _interp(agent.features, int(agent.last), tau_y), rtol=1e-5, atol=1e-5)
    # The expert's demonstration from a standard start (v = 0) to the goal; the pendulum's from hanging at rest.
    assert PARAMS.car.start_low <= expert.features[0, 0] <= PARAMS.car.start_high and expert.features[0, 1] == 0
    np.testing.assert_array_equal(agent.features[0], [0.0, 0.0])


def test_mc2pendulum_ot__the_sides_draw_from_their_own_keys(draws):
    k_x, k_y, _ = draws
    fn = jax.jit(mp.unpaired_samples, static_argnums=3)
    x_u, y_u = (np.asarray(a) for a in fn(PARAMS, k_x, k_y, M))
    x_b, y_b = (np.asarray(a) for a in fn(PARAMS, k_x, jax.random.key(11), M))
    np.testing.assert_array_equal(x_b, x_u)
    assert not np.array_equal(y_b, y_u)
    x_c, y_c = (np.asarray(a) for a in fn(PARAMS, jax.random.key(12), k_y, M))
    np.testing.assert_array_equal(y_c, y_u)
    assert not np.array_equal(x_c, x_u)


def test_mc2pendulum_ot__the_domain_offers_them_and_refuses_an_unpaired_sweep():
    cfg = {"domain": {"name": "mc2pendulum"}, "features": {"kind": "rbf"}, "lscde": {"standardize": True},
           "experiment": {"methods": ["Proposed", "Proposed (OT)"], "n_reps": 2, "figures": False},
           "alignment": {"kind": "fgw", "n_unpaired": 40}}
    s = config.load(cfg)
    dom = mp.build(s)
    x_u, y_u = dom.unpaired_samples(dom.params, jax.random.key(0), jax.random.key(1), 40)
    assert x_u.shape == y_u.shape == (40, 2) and bool(jnp.all(jnp.isfinite(x_u))) and bool(jnp.all(jnp.isfinite(y_u)))
    with pytest.raises(config.ConfigError) as err:
        config.load({**cfg, "experiment": {**cfg["experiment"], "sweep": {"n_unpaired": [0, 40]}}})
    assert err.value.key == "experiment.sweep.n_unpaired" and "\n" not in str(err.value)
