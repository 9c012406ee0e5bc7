"""A small end-to-end run through ``python -m jaxal``: files, formats, and results that must hold."""

from __future__ import annotations

import csv
import json

from jaxal.report import CSV_HEADER
from tests.conftest import TINY_GRID, run_cli


def test_cli__grid_smoke_run_writes_every_output(tmp_path):
    run_dir = tmp_path / "run"
    proc = run_cli([a for a in TINY_GRID if not a.startswith("experiment.figures")], run_dir)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Table I" in proc.stdout and "Table II" in proc.stdout
    for name in ("results.json", "table1.csv", "table1.md", "table2.csv", "table2.md", "fig2_reward.png"):
        assert (run_dir / name).exists(), name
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
