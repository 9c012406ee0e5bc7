"""Proposed (OT) as a method of the batch (docs/alignment.md): the alignment config's rules, the unpaired sweep axis
crossed with n_paired in one batch, the method against Proposed where it has no unpaired samples, and couplings
that stop on their cap reported in the summary; tiny grids, CPU-fast."""

from __future__ import annotations

import numpy as np
import pytest

from jaxal import config, report, runner
from jaxal.domains import grid3d2d
from jaxal.engine import batch, plan, repetition
from tests.conftest import tiny_grid_dict

OT = ["Proposed", "Proposed (OT)"]


def _settings(**overrides) -> config.Settings:
    base = {"experiment.methods": OT, "alignment.kind": "fgw", "alignment.n_unpaired": 30}
    return config.load(tiny_grid_dict(**{**base, **overrides}))


@pytest.fixture(scope="module")
def swept():
    s = _settings(**{"experiment.sweep": {"n_paired": [5, 10], "n_unpaired": [0, 30]}})
    dom = grid3d2d.build(s)
    return s, dom, batch.run_batch(dom, s, config.hypers(s))


def test_alignment__sweep_points_cross_n_paired_with_n_unpaired_in_one_batch(swept):
    s, dom, res = swept
    assert plan.sweep_points(s) == ((5, 0), (10, 0), (5, 30), (10, 30))  # one column group per n_unpaired
    assert res.batch_shape == (len(dom.condition_labels), len(OT), 4, s.experiment.n_reps)
    assert res.metrics["policy_loss_1e-2"].shape == res.batch_shape
    assert res.fit["coupling_converged"].shape == res.fit["coupling_iters"].shape == (4, s.experiment.n_reps)
    labels = runner.condition_labels(dom, s)
    assert labels == [f"{c} n_paired={n} n_unpaired={m}" for c in dom.condition_labels
                      for n, m in plan.sweep_points(s)]
    (spec,) = grid3d2d.tables(s)
    assert spec.name == s.experiment.name and spec.metrics == ("policy_loss_1e-2",)
    # Points without unpaired samples solve nothing: 0 outer iterations, converged by definition.
    assert np.all(res.fit["coupling_iters"][:2] == 0) and np.all(res.fit["coupling_converged"][:2])
    assert np.all(res.fit["coupling_iters"][2:] > 0)


def test_alignment__without_unpaired_samples_the_method_is_proposed(swept):
    """With 0 unpaired samples the coupled pairs all weigh 0: the fit sees Proposed's pairs, folds and (the
    centres drawn among valid pairs only) centres, so its row equals Proposed's bit for bit."""
    s, _, res = swept
    i, j = OT.index("Proposed"), OT.index("Proposed (OT)")
    np.testing.assert_array_equal(res.theta[:, j, :2], res.theta[:, i, :2])
    np.testing.assert_array_equal(res.metrics["policy_loss_1e-2"][:, j, :2], res.metrics["policy_loss_1e-2"][:, i, :2])
    # ... and Proposed does not depend on the unpaired samples at all.
    np.testing.assert_array_equal(res.theta[:, i, :2], res.theta[:, i, 2:])
    # With them the coupled fit differs.
    assert not np.array_equal(res.theta[:, j, 2:], res.theta[:, i, 2:])


def test_alignment__non_converged_couplings_are_counted_in_the_summary():
    s = _settings(**{"alignment.n_iters": 1, "alignment.min_iters": 0, "alignment.tol": 1e-12,
                     "experiment.n_reps": 1})
    dom = grid3d2d.build(s)
    res = batch.run_batch(dom, s, config.hypers(s))
    converged = res.fit["coupling_converged"]
    assert converged.shape == (1, 1) and not converged.any()
    assert runner.summary(res, s)["coupling_not_converged"] == 1


def test_alignment__nothing_couples_by_default():
    s = config.load(tiny_grid_dict())
    assert "Proposed (OT)" not in s.experiment.methods and s.alignment.kind == "none"
    spec = repetition.repetition_spec(grid3d2d.build(s), s)
    assert spec.coupling_static is None and plan.sweep_points(s) == ((s.domain.n_paired, 0),)


@pytest.mark.parametrize("overrides, key", [
    ({"alignment.kind": "none"}, "alignment.kind"),
    ({"experiment.methods": ["Proposed"], "experiment.sweep": {"n_paired": [5, 10], "n_unpaired": [0, 30]}},
     "experiment.sweep.n_unpaired"),
    ({"experiment.sweep": {"n_paired": [5, 10], "n_unpaired": [30, 30]}}, "experiment.sweep.n_unpaired"),
    ({"experiment.sweep": {"n_paired": [5, 10], "n_unpaired": [0, -5]}}, "experiment.sweep.n_unpaired"),
    ({"alignment.epsilon": -0.1}, "alignment.epsilon"),
    ({"alignment.min_iters": 6, "alignment.n_iters": 5}, "alignment.min_iters"),
])
def test_alignment__bad_settings_name_their_key(overrides, key):
    with pytest.raises(config.ConfigError) as err:
        _settings(**overrides)
    assert err.value.key == key and "\n" not in str(err.value)


def test_alignment__a_domain_without_unpaired_samples_refuses_the_method():
    s = _settings()
    dom = grid3d2d.build(s)._replace(unpaired_samples=None)
    with pytest.raises(config.ConfigError, match=r"experiment\.methods=.*Domain\.unpaired_samples"):
        repetition.repetition_spec(dom, s)


def test_alignment__config_yaml_holds_the_defaults():
    from omegaconf import OmegaConf

    from tests.conftest import REPO

    yaml = OmegaConf.to_container(OmegaConf.load(f"{REPO}/configs/config.yaml"))["alignment"]
    assert config.AlignmentConfig(**yaml) == config.AlignmentConfig()


def test_alignment__an_empty_coupling_stops_at_its_minimum_of_iterations():
    """A sweep point without unpaired samples must not hold the vmapped GW loop to a real problem's iterations."""
    import jax.numpy as jnp

    from jaxal.core import coupling

    x, y = jnp.arange(30.0).reshape(10, 3) % 7, jnp.arange(20.0).reshape(10, 2) % 5
    static = coupling.CouplingStatic()
    hyper = coupling.CouplingHyper(jnp.float32(0.01), jnp.float32(1.0))
    out = coupling.couple(x, y, jnp.zeros(10), jnp.zeros(10), x[:3], y[:3], jnp.ones(3), hyper, static)
    assert np.all(np.asarray(out.plan) == 0) and bool(out.converged)
    assert int(out.n_iters) <= static.min_iters + 1


def test_alignment__per_repetition_rows_name_their_unpaired_count(swept):
    """A coupled run's per_repetition.csv carries each row's n_unpaired as a last column, which jaxal.collect
    stacks as a further column."""
    import csv

    s, dom, res = swept
    text = report.per_repetition_csv(res.metrics, dom.condition_labels, OT, plan.point_labels(s),
                                     unpaired=[m for _, m in plan.sweep_points(s)])
    rows = list(csv.DictReader(text.splitlines()))
    assert list(rows[0]) == [*report.PER_REPETITION_HEADER, "n_unpaired"]
    pairs = {(r["n_paired"], r["n_unpaired"]) for r in rows}
    assert pairs == {("5", "0"), ("10", "0"), ("5", "30"), ("10", "30")}
    loss = [r for r in rows if r["method"] == "Proposed (OT)" and r["metric"] == "policy_loss_1e-2"
            and r["n_paired"] == "10" and r["n_unpaired"] == "30" and r["condition"] == dom.condition_labels[0]]
    assert [float(r["value"]) for r in loss] == pytest.approx(
        res.metrics["policy_loss_1e-2"][0, OT.index("Proposed (OT)"), 3].tolist())
    plain = report.per_repetition_csv(res.metrics, dom.condition_labels, OT, plan.point_labels(s))
    assert plain.splitlines()[0] == ",".join(report.PER_REPETITION_HEADER)


def test_alignment__zero_pairs_is_gw_alone_and_plain_mappings_are_left_out():
    """A sweep of a run that couples may go down to 0 paired samples: Proposed (OT) then couples by GW alone
    (no anchors) and fits on the coupling's pairs; a mapping with nothing to learn from (Proposed at 0 pairs,
    Proposed (OT) at 0 pairs and 0 unpaired) is no number: NaN in the metrics, no table cell, no per-repetition
    row, not counted in the summary. The baselines need no pairs."""
    methods = ["Proposed", "Proposed (OT)", "Optimal"]
    s = _settings(**{"experiment.methods": methods, "experiment.n_reps": 1, "domain.goals": [[4, 4, 4]],
                     "experiment.sweep": {"n_paired": [0, 5], "n_unpaired": [0, 30]}})
    assert plan.sweep_points(s) == ((0, 0), (5, 0), (0, 30), (5, 30))
    np.testing.assert_array_equal(plan.applicable(s), [[False, True, False, True],    # Proposed
                                                       [False, True, True, True],     # Proposed (OT)
                                                       [True, True, True, True]])     # Optimal
    dom = grid3d2d.build(s)
    raw = batch.run_batch(dom, s, config.hypers(s))
    res = runner.without_inapplicable(raw, s)
    loss = res.metrics["policy_loss_1e-2"][0]  # [M, S, R]
    assert np.all(np.isnan(loss[0, [0, 2]])) and np.all(np.isnan(loss[1, 0]))
    assert np.all(np.isfinite(loss[1, 1:])) and np.all(np.isfinite(loss[2]))
    np.testing.assert_array_equal(res.metrics["reirl_iters"], raw.metrics["reirl_iters"])  # counts kept as they are
    # GW alone at (0, 30): a real coupling ran, with no anchor to pin its symmetry.
    assert int(res.fit["coupling_iters"][2, 0]) > 0 and bool(res.fit["coupling_converged"][2, 0])
    # The summary counts the applicable runs only: 9 (method, point) runs of 12 apply.
    summ = runner.summary(res, s)
    assert sum(summ["reirl_stop_reasons"].values()) == 9
    assert summ["lscde_all_alpha_zero"] == 0  # the plain fit at 0 pairs has no data and is not counted
    assert int(np.sum(raw.fit["all_alpha_zero"])) >= 1
    labels = runner.condition_labels(dom, s)
    include = runner.include_mask(dom, s)
    rows = report.long_rows({k: runner.flatten_sweep(v) for k, v in res.metrics.items()}, methods, labels,
                            ["policy_loss_1e-2"], include)
    cells = {(r["method"], r["condition"]) for r in rows}
    assert ("Proposed", labels[0]) not in cells and ("Proposed", labels[2]) not in cells
    assert ("Proposed (OT)", labels[2]) in cells and ("Proposed (OT)", labels[0]) not in cells
    assert all(np.isfinite(r["mean"]) for r in rows)
    # results.json's per_repetition: null for every metric of those cells, counts included.
    ok = runner.flatten_sweep(np.broadcast_to(plan.applicable(s)[None], res.batch_shape[:3]))
    per_rep = runner.per_repetition(res, labels, methods, ok)
    assert per_rep[labels[0]]["Proposed"]["reirl_iters"] == [None]
    assert per_rep[labels[2]]["Proposed (OT)"]["reirl_iters"].tolist() == raw.metrics["reirl_iters"][0, 1, 2].tolist()
