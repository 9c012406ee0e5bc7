"""A small end-to-end run through ``python -m jaxal``: files, formats, and results that must hold."""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest

from jaxal.report import CSV_HEADER
from tests.conftest import TINY_GRID, run_cli


def test_cli__grid_smoke_run_writes_every_output(tmp_path):
    run_dir = tmp_path / "run"
    umask = os.umask(0o022)  # inherited by the run
    try:
        proc = run_cli([a for a in TINY_GRID if not a.startswith("experiment.figures")], run_dir)
    finally:
        os.umask(umask)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Table I" in proc.stdout and "Table II" in proc.stdout
    for name in ("results.json", "table1.csv", "table1.md", "table2.csv", "table2.md", "fig2_reward.png",
                 "per_repetition.csv", "artifacts.npz"):
        assert (run_dir / name).exists(), name
        assert os.stat(run_dir / name).st_mode & 0o777 == 0o644, name  # every output, figures included
    with open(run_dir / "table1.csv") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == CSV_HEADER
    methods = {r[0] for r in rows[1:]}
    assert methods == {"Proposed", "Proposed (density)", "Proposed (per-dim)", "LinearRegression", "Optimal", "Random"}
    assert {r[1] for r in rows[1:]} == {"(3,3,3)", "(4,4,1)"}
    res = json.loads((run_dir / "results.json").read_text())
    assert res["batch_shape"] == [2, 6, 1, 2]
    lc = res["lscde"]  # the per-dimension widths of every repetition, expert dimensions first: [n_sweep, reps, 3 + 2]
    assert len(lc["per_dim_sigma"][0]) == 2 and len(lc["per_dim_sigma"][0][0]) == 5
    assert len(lc["per_dim_off"][0][0]) == 5 and all(s <= t for s, t in zip(lc["per_dim_score"][0],
                                                                           lc["shared_score"][0], strict=True))
    assert res["timing"]["compile_s"] > 0 and res["timing"]["run_s"] > 0
    assert "jax" in res["environment"] and "device" in res["environment"]
    optimal = res["per_repetition"]["(3,3,3)"]["Optimal"]
    assert optimal["policy_loss_1e-2"] == [0.0, 0.0]
    assert optimal["terminal_x"] == [3.0, 3.0] and optimal["terminal_y"] == [3.0, 3.0]
    with open(run_dir / "table2.csv") as fh:
        metrics = {r["metric"] for r in csv.DictReader(fh)}
    assert metrics == {"terminal_x", "terminal_y"}


def test_cli__tables_are_the_per_repetition_mean_and_sample_sd(tmp_path):
    """Every row of every table: mean and sd (ddof = 1) recomputed from results.json's per-repetition values,
    and the Markdown table shows the same numbers."""
    run_dir = tmp_path / "run"
    proc = run_cli([*TINY_GRID, "experiment.n_reps=3"], run_dir)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads((run_dir / "results.json").read_text())
    per = res["per_repetition"]
    names = {"table1": {"policy_loss_1e-2"}, "table1_classic": {"policy_loss_classic"},
             "table2": {"terminal_x", "terminal_y"}}
    for name, metrics in names.items():
        with open(run_dir / f"{name}.csv") as fh:
            rows = list(csv.DictReader(fh))
        assert {r["metric"] for r in rows} == metrics
        assert len(rows) == len(metrics) * len(res["methods"]) * len(res["conditions"])
        md = (run_dir / f"{name}.md").read_text()
        for row in rows:
            values = np.asarray(per[row["condition"]][row["method"]][row["metric"]], np.float64)
            assert values.shape == (3,) and int(row["n"]) == 3
            assert float(row["mean"]) == pytest.approx(values.mean(), rel=1e-5, abs=1e-9), (name, row)
            assert float(row["sd"]) == pytest.approx(values.std(ddof=1), rel=1e-5, abs=1e-9), (name, row)
        digits = {"table1": 2, "table1_classic": 4, "table2": 1}[name]  # grid3d2d.tables
        for method in res["methods"]:
            line = next(ln for ln in md.splitlines() if ln.startswith(f"| {method} (sd) |"))
            cells = [float(c) for c in line.strip().strip("|").split("|")[1:]]
            want = [np.std(per[c][method][m], ddof=1) for c in res["conditions"] for m in sorted(metrics)]
            np.testing.assert_allclose(cells, want, atol=0.51 * 10.0**-digits, err_msg=(name, method))
