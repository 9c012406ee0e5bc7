"""The paper's values beside jaxal's: jaxal/paper_values.csv holds every cell of Tables I-IV as the paper prints
them, the verdict rule, the tables' paper rows and summary lines, which conditions each domain matches to the
paper's, and the diagnostics in words."""

from __future__ import annotations

import csv
import io
import math
import os

import pytest

from jaxal import config, paper, report
from jaxal.domains.base import PaperRef
from tests.conftest import REPO, run_cli, tiny_grid_dict

# The paper's tables as it prints them (rows "<method> (mean)" / "(sd)", its columns in order), typed from the paper
# independently of paper_values.csv.
PRINTED = {
    "I": {"Proposed": ("1.62 1.45 1.83", "0.73 0.64 0.86"), "Optimal": ("0 0 0", "0 0 0"),
          "Random": ("5.16 7.38 7.75", "1.92 2.91 2.43")},
    "II": {"Proposed": ("6.9 7.0 11.8 11.8 11.5 11.7", "1.3 0.8 0.9 1.1 1.4 1.2"),
           "Optimal": ("7.0 7.0 12.0 12.0 12.0 12.0", "0.0 0.0 0.0 0.0 0.0 0.0"),
           "Random": ("7.6 8.2 8.0 7.4 8.0 5.7", "2.8 3.8 4.9 4.3 4.2 4.2")},
    "III": {"Proposed": ("4.49 2.84 1.35 1.59 1.54 1.31", "1.53 1.78 0.76 0.69 0.66 0.68")},
    "IV": {"Proposed": ("0.04 0.95 0.05 1.84 0.13 2.72", "0.32 0.07 0.43 0.12 0.42 0.16"),
           "Optimal": ("0.00 1.00 0.00 2.00 0.00 3.00", "0.00 0.00 0.00 0.00 0.00 0.00"),
           "Random": ("0.10 -0.15 0.28 -0.35 0.13 -0.13", "0.76 0.67 1.24 1.12 1.65 1.24")},
}
GOALS = ("(7,7,7)", "(12,12,3)", "(12,12,12)")
COLUMNS = {
    "I": [(g, "policy_loss_1e-2") for g in GOALS],
    "II": [(g, f"terminal_{a}") for g in GOALS for a in "xy"],
    "III": [(str(n), "policy_loss_1e-2") for n in (10, 25, 50, 100, 150, 200)],
    "IV": [("a", f"end{i}_{a}") for i in (1, 2, 3) for a in "xy"],
}


def test_paper_values__every_printed_cell_is_there_once_with_its_source():
    cells = paper.cells()
    expected = set()
    for table, rows in PRINTED.items():
        for method, (means, sds) in rows.items():
            for (column, metric), mean, sd in zip(COLUMNS[table], means.split(), sds.split(), strict=True):
                cell = cells[(table, method, column, metric)]
                assert (cell.mean, cell.sd, cell.n) == (float(mean), float(sd), 20), cell
                assert cell.source.startswith(f"Table {table}, rows '"), cell.source
                expected.add((table, method, column, metric))
    # Beyond the tables only the text's one number for Fig. 5 (all 5 trials swing up).
    assert set(cells) - expected == {("Fig. 5", "Proposed", "swing-up", "success_share")}
    fig5 = cells[("Fig. 5", "Proposed", "swing-up", "success_share")]
    assert (fig5.mean, fig5.sd, fig5.n) == (1.0, 0.0, 5) and "across all trials" in fig5.source


def test_paper_values__ship_in_the_package_data():
    with open(os.path.join(REPO, "setup.py")) as fh:
        assert '"paper_values.csv"' in fh.read()
    assert os.path.isfile(paper.PATH) and paper.PATH.startswith(os.path.join(REPO, "jaxal"))


def test_verdict__inside_the_paper_sd_band_is_within_and_the_printed_precision_widens_a_zero_sd():
    cell = paper.lookup("I", "Proposed", "(7,7,7)", "policy_loss_1e-2")  # 1.62 +- 0.73
    assert paper.verdict(1.62 + 0.73, cell) == paper.WITHIN
    assert paper.verdict(1.62 - 0.73, cell) == paper.WITHIN
    assert paper.verdict(1.62 + 0.7301, cell) == paper.OUTSIDE
    assert paper.verdict(0.88, cell) == paper.OUTSIDE
    assert paper.verdict(math.nan, cell) == paper.OUTSIDE
    assert paper.verdict_text(0.93, cell, 2) == "within (-0.69)"
    zero = paper.lookup("IV", "Optimal", "a", "end1_y")  # 1.00 +- 0.00, printed with 2 decimals
    assert zero.half_width == pytest.approx(0.005)
    assert paper.verdict(1.004, zero) == paper.WITHIN and paper.verdict(1.006, zero) == paper.OUTSIDE


def test_summary__counts_per_method():
    pairs = [("Proposed", "within"), ("Proposed", "outside"), ("Random", "within")]
    assert paper.summary(pairs, "I") == "Table I: Proposed 1/2, Random 1/1 cells within the paper's band"
    assert paper.summary([], "Fig. 5") == "Fig. 5: no cell with a paper value in this run"


def _rows(methods=("Proposed", "LinearRegression", "Optimal"), conditions=GOALS, mean=1.0):
    return [dict(method=m, condition=c, metric="policy_loss_1e-2", mean=mean, sd=0.5, n=20)
            for m in methods for c in conditions]


def test_paper_layout__paper_rows_verdicts_summary_rule_and_reading():
    ref = PaperRef("I", {"(7,7,7)": "(7,7,7)", "(12,12,3)": "(12,12,3)"})  # (12,12,12) not the paper's here
    rows = report.with_paper(_rows(), ref)
    md = report.paper_layout(rows, "Table I", {}, 2, ref, "why the rows look so")
    lines = md.splitlines()
    assert "| Proposed, paper (mean) | 1.62 | 1.45 |  |" in lines
    assert "| Proposed, paper (sd) | 0.73 | 0.64 |  |" in lines
    assert "| Proposed vs paper | within (-0.62) | within (-0.45) |  |" in lines
    assert "| Optimal vs paper | outside (+1.00) | outside (+1.00) |  |" in lines
    assert not any(line.startswith("| LinearRegression, paper") for line in lines)  # no paper row: jaxal's own
    assert "Table I: Proposed 2/2, Optimal 0/2 cells within the paper's band." in lines
    assert any(paper.RULE in line for line in lines) and "Reading: why the rows look so" in lines
    # The CSV keeps jaxal's columns first and adds the paper's; a cell without a paper value has them empty.
    table = list(csv.DictReader(io.StringIO(report.rows_to_csv(rows))))
    assert list(table[0])[:6] == list(report.CSV_HEADER) and list(table[0])[6:] == list(paper.CSV_COLUMNS)
    assert (table[0]["paper_mean"], table[0]["verdict"], table[0]["paper_table"]) == ("1.62", "within", "I")
    assert table[2]["paper_mean"] == "" and table[3]["verdict"] == ""  # (12,12,12); LinearRegression


def test_paper_layout__relabelled_methods_match_and_no_match_says_so():
    ref = PaperRef("Fig. 5", {"swing-up": "swing-up"})
    rows = [{**r, "metric": "success_share"} for r in _rows(("LSCDE",), ("swing-up",), 1.0)]
    rows = report.with_paper(rows, ref, {"LSCDE": "Proposed"})
    md = report.paper_layout(rows, "Fig. 5", {}, 2, ref)
    assert "| LSCDE vs paper | within (+0.00) |" in md and "Fig. 5: LSCDE 1/1 cells within" in md
    unmatched = report.with_paper(_rows(), PaperRef("I", {}))
    assert report.rows_to_csv(unmatched).splitlines()[0] == ",".join(report.CSV_HEADER)  # no empty paper columns
    plain = report.paper_layout(unmatched, "Table I", {}, 2, PaperRef("I", {}))
    assert "no cell with a paper value in this run (its conditions or settings are not the paper's)" in plain
    assert "paper (mean)" not in plain and "Paper rows" not in plain
    assert "Reading" not in report.paper_layout(_rows(), "t", {}, 2)  # no ref, no note: the table alone


def _settings(domain: str, **overrides):
    if domain == "grid3d2d":
        cfg = tiny_grid_dict(**overrides)
    else:
        cfg = {"domain": {"name": domain}}
        for key, value in overrides.items():
            section, name = key.split(".", 1)
            cfg.setdefault(section, {})[name] = value
    return config.load(cfg)


def _refs(module, s) -> dict:
    return {spec.name: spec.paper for spec in module.tables(s)}


def test_grid_tables__paper_columns_only_for_the_papers_grid_goals_and_sweep():
    from jaxal.domains import grid3d2d

    paper_grid = {"domain.expert_shape": [15, 15, 15], "domain.agent_shape": [15, 15]}
    refs = _refs(grid3d2d, _settings("grid3d2d", **paper_grid, **{"domain.goals": [[7, 7, 7], [3, 3, 3]]}))
    assert refs["table1"] == PaperRef("I", {"(7,7,7)": "(7,7,7)"}) and refs["table1_classic"] is None
    assert refs["table2"] == PaperRef("II", {"(7,7,7)": "(7,7,7)"})
    assert _refs(grid3d2d, _settings("grid3d2d"))["table1"] == PaperRef("I", {})  # a 5x5x5 grid: not the paper's
    sweep = _settings("grid3d2d", **paper_grid, **{"domain.goals": [[12, 12, 12]], "experiment.name": "table3",
                                                   "experiment.sweep": {"n_paired": [10, 20, 25]}})
    assert _refs(grid3d2d, sweep)["table3"] == PaperRef("III", {"10": "10", "25": "25"})
    two = _settings("grid3d2d", **paper_grid, **{"domain.goals": [[12, 12, 12], [7, 7, 7]], "experiment.name": "t",
                                                 "experiment.sweep": {"n_paired": [10, 20]}})
    assert _refs(grid3d2d, two)["t"] == PaperRef("III", {"(12,12,12) n_paired=10": "10"})


def test_linkarms_tables__condition_a_only_as_the_paper_ran_it():
    from jaxal.domains import linkarms

    assert _refs(linkarms, _settings("linkarms"))["table4"] == PaperRef("IV", {"a": "a"})
    moved = _settings("linkarms", **{"domain.agent_init": [-90.0, -90.0, -67.5]})
    assert _refs(linkarms, moved)["table4"] == PaperRef("IV", {})
    for spec in linkarms.tables(_settings("linkarms")):
        assert spec.note  # every table carries its reading


def test_grid_run__the_papers_grid_shows_the_paper_beside_every_table(tmp_path):
    """A real (small) run on the paper's 15^3 -> 15^2 grid: console, .md and .csv carry the paper's cells."""
    args = ["domain=grid3d2d", "domain.n_paired=20", "domain.n_demos=5", "domain.horizon=10", "lscde.n_kernels=20",
            "lscde.sigma_grid=[0.3,1.0]", "lscde.lambda_grid=[0.1,1.0]", "reirl.n_samples=50", "reirl.n_iters=30",
            "vi.n_sweeps=100", "experiment.n_reps=2", "experiment.figures=false",
            "experiment.methods=[Proposed,Optimal]"]
    proc = run_cli(args, tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name, table in (("table1", "I"), ("table2", "II")):
        md = (tmp_path / f"{name}.md").read_text()
        assert md in proc.stdout  # the console prints the same tables
        assert "| Proposed, paper (mean) |" in md and "| Optimal vs paper |" in md
        assert f"Table {table}: Proposed " in md and "Reading: " in md
        rows = list(csv.DictReader(open(tmp_path / f"{name}.csv")))
        assert {r["paper_table"] for r in rows} == {table} and {r["verdict"] for r in rows} <= {"within", "outside"}
        for r in rows:  # the verdict follows from the columns beside it
            band = max(float(r["paper_sd"]), 0.5 * 10.0 ** -paper.lookup(table, r["method"], r["condition"],
                                                                          r["metric"]).decimals)
            inside = abs(float(r["mean"]) - float(r["paper_mean"])) <= band * (1 + 1e-9) + 1e-12
            assert r["verdict"] == ("within" if inside else "outside"), r
    # The convergence line on the console says what its counts mean.
    assert "REIRL (the reward estimator) ran a median of" in proc.stdout + proc.stderr


def test_diagnostics__every_count_in_words():
    summary = {"lscde_fallbacks": 3, "argmax_unstable": 16, "vi_residual_max": 4.5, "domain_count": 2,
               "reirl_grad_norm_median": {"Proposed": 1.0}}
    lines = report.diagnostics_lines(summary)
    assert lines[0].startswith("3: demonstration samples with no LSCDE kernel mass") and "`lscde_fallbacks`" in lines[0]
    assert lines[1].startswith("16: learned rewards whose highest state(s) still changed")
    assert lines[2].startswith("4.5: the largest change of the values")
    assert lines[3] == "`domain_count`: 2" and len(lines) == 4  # a domain's own count keeps its key; dicts stay out
    text = report.convergence_text({"reirl_iters": {"median": 60.0, "max": 80},
                                    "reirl_stop_reasons": {"cap": 0, "gradient": 60, "direction": 300},
                                    "vi_sweeps": {"median": 500.0, "max": 650}})
    assert "0 ran up to the iteration cap reirl.n_iters; 60 converged" in text
    assert "300 stopped when theta's direction had settled" in text
    assert ". Value iteration ran a median of 500 sweeps (max 650)" in text
    from jaxal.core import reirl

    assert set(report.STOP_WORDS) == set(reirl.STOP_REASONS)  # every stop reason has its words
