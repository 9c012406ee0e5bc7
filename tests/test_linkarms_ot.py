"""Proposed (OT) on the link arms (docs/alignment.md, "On the other domains"): the domain's unpaired samples
(``linkarms.unpaired_samples``) and one small coupled batch through the engine."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from jaxal import config
from jaxal.domains import linkarms as L
from jaxal.engine import batch, plan

OT = ["Proposed", "Proposed (OT)"]


def arms_settings(**overrides) -> config.Settings:
    cfg = {"domain": {"name": "linkarms"}, "reirl": {"n_samples": 64, "n_iters": 50}, "vi": {"n_sweeps": 400},
           "experiment": {"n_reps": 1, "figures": False}}
    for key, value in overrides.items():
        section, name = key.split(".", 1)
        cfg.setdefault(section, {})[name] = value
    return config.load(cfg)


@pytest.fixture(scope="module")
def arms():
    s = arms_settings()
    return s, L.build(s)


def _rows_in(samples: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Index of each row of ``samples`` in ``table`` (-1 where it is none of its rows)."""
    eq = np.all(samples[:, None, :] == table[None, :, :], axis=-1)
    return np.where(eq.any(axis=1), eq.argmax(axis=1), -1)


def test_linkarms_ot__unpaired_samples_are_fig3_postures_drawn_per_space(arms):
    _, dom = arms
    p = dom.params
    k_x, k_y = jax.random.split(jax.random.key(3))
    m = 400
    x_u, y_u = (np.asarray(a) for a in dom.unpaired_samples(p, k_x, k_y, m))
    assert x_u.shape == (m, 4) and y_u.shape == (m, 6) and x_u.dtype == y_u.dtype == np.float32
    # Every sample is a posture of Fig. 3's pairs, in its own space's features (the end points the mapping uses).
    ix, iy = _rows_in(x_u, np.asarray(p.pair_x)), _rows_in(y_u, np.asarray(p.pair_y))
    assert np.all(ix >= 0) and np.all(iy >= 0)
    # Unit links: consecutive end points 1 apart, so each coordinate lies in [-n_links, n_links].
    for feats, n_links in ((x_u, 2), (y_u, 3)):
        ends = np.concatenate([np.zeros((m, 1, 2)), feats.reshape(m, n_links, 2)], axis=1).astype(np.float64)
        np.testing.assert_allclose(np.linalg.norm(np.diff(ends, axis=1), axis=-1), 1.0, atol=1e-6)
    # Uniform over the 48 postures with replacement: m = 400 draws hit most of them, each about m / 48 times.
    for idx in (ix, iy):
        counts = np.bincount(idx, minlength=L.N_PAIRS)
        assert counts.sum() == m and np.count_nonzero(counts) >= 40 and counts.max() < 4 * m / L.N_PAIRS
    # Independent sides: the expert draw depends on k_x only, the agent's on k_y only, and not in step.
    x_b, y_b = (np.asarray(a) for a in dom.unpaired_samples(p, k_x, jax.random.key(7), m))
    np.testing.assert_array_equal(x_b, x_u)
    assert not np.array_equal(y_b, y_u)
    assert np.mean(ix == iy) < 0.2  # the same pair index on both sides only by chance (1 / 48 expected)


@pytest.fixture(scope="module")
def coupled_run():
    s = arms_settings(**{"experiment.methods": OT, "alignment.kind": "fgw",
                         "experiment.sweep": {"n_paired": [5], "n_unpaired": [0, 60]}})
    dom = L.build(s)
    return s, dom, batch.run_batch(dom, s, config.hypers(s))


def test_linkarms_ot__a_tiny_coupled_run_goes_through(coupled_run):
    s, dom, res = coupled_run
    assert plan.sweep_points(s) == ((5, 0), (5, 60))
    assert res.batch_shape == (2, len(OT), 2, 1)
    assert res.fit["coupling_converged"].shape == (2, 1) and bool(np.all(res.fit["coupling_converged"]))
    assert int(res.fit["coupling_iters"][0, 0]) == 0 and int(res.fit["coupling_iters"][1, 0]) > 0
    for name in L.END_METRICS:
        assert np.all(np.isfinite(res.metrics[name]))
    i, j = OT.index("Proposed"), OT.index("Proposed (OT)")
    # Without unpaired samples the coupled row is Proposed's bit for bit; with them its fit differs.
    np.testing.assert_array_equal(res.theta[:, j, 0], res.theta[:, i, 0])
    assert not np.array_equal(res.theta[:, j, 1], res.theta[:, i, 1])
