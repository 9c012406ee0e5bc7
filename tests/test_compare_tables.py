"""scripts/compare_tables.py on tiny synthetic reproduce outputs: identical tables exit 0, any changed cell, row,
header or missing table or part exits 1 and is named, a folder without tables exits 2."""

from __future__ import annotations

import importlib.util
import io
import os
import shutil
import subprocess
import sys

import pytest

from tests.conftest import REPO

SCRIPT = os.path.join(REPO, "scripts", "compare_tables.py")
_spec = importlib.util.spec_from_file_location("compare_tables", SCRIPT)
compare_tables = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(compare_tables)

TABLE1 = ('method,condition,metric,mean,sd,n\nProposed,"(7,7,7)",policy_loss_1e-2,0.925577,0.714723,20\n'
          'Random,"(7,7,7)",policy_loss_1e-2,18.4,3.1,20\n')
TABLE3 = "method,condition,metric,mean,sd,n\nProposed,10,policy_loss_1e-2,3.03683,1.50526,20\n"


def _run_folder(root, stamp="2026-01-01_10-00-00", tables=None):
    """``<root>/<stamp>/<part>/<table>.csv`` as python -m jaxal.reproduce writes them, plus a non-table file."""
    tables = tables or {"grid/table1.csv": TABLE1, "table3/table3.csv": TABLE3}
    run = root / stamp
    for rel, text in tables.items():
        (run / rel).parent.mkdir(parents=True, exist_ok=True)
        (run / rel).write_text(text)
    (run / "grid" / "results.json").write_text('{"timing": {"run_s": 1.0}}')
    return run


def _main(*args) -> tuple[int, str]:
    out = io.StringIO()
    return compare_tables.main([str(a) for a in args], out=out), out.getvalue()


def test_compare_tables__identical_runs_exit_0(tmp_path):
    a, b = _run_folder(tmp_path / "a"), _run_folder(tmp_path / "b")
    (b / "grid" / "results.json").write_text('{"timing": {"run_s": 2.0}}')  # timings are not tables
    rc, text = _main(a, b)
    assert rc == 0, text
    assert "grid/table1.csv: identical" in text and "table3/table3.csv: identical" in text
    assert "2 identical, 0 differ, 0 missing" in text


def test_compare_tables__one_changed_cell_is_named_by_file_line_and_column(tmp_path):
    a = _run_folder(tmp_path / "a")
    b = _run_folder(tmp_path / "b", tables={"grid/table1.csv": TABLE1.replace("0.714723", "0.714724"),
                                            "table3/table3.csv": TABLE3})
    rc, text = _main(a, b)
    assert rc == 1, text
    assert "grid/table1.csv: DIFFERS (1 difference)" in text
    assert 'line 2 (method=Proposed, condition=(7,7,7), metric=policy_loss_1e-2, mean=0.925577), column sd: ' \
           "0.714723 -> 0.714724" in text
    assert "table3/table3.csv: identical" in text


def test_compare_tables__missing_part_table_and_row_exit_1(tmp_path):
    a = _run_folder(tmp_path / "a")
    b = _run_folder(tmp_path / "b", tables={"grid/table1.csv": TABLE1})
    rc, text = _main(a, b)
    assert rc == 1 and "table3/: part missing in after" in text, text
    rc, text = _main(b, a)
    assert rc == 1 and "table3/: part missing in before" in text, text

    c = _run_folder(tmp_path / "c", tables={"grid/table1.csv": TABLE1, "grid/table2.csv": TABLE3,
                                            "table3/table3.csv": TABLE3})
    rc, text = _main(a, c)
    assert rc == 1 and "grid/table2.csv: missing in before" in text, text

    d = _run_folder(tmp_path / "d", tables={"grid/table1.csv": TABLE1 + "Optimal,\"(7,7,7)\",x,0,0,20\n",
                                            "table3/table3.csv": TABLE3.replace(",sd,", ",std,")})
    rc, text = _main(a, d)
    assert rc == 1, text
    assert "rows: 2 -> 3" in text and 'line 4 only after: Optimal,(7,7,7),x,0,0,20' in text
    assert "header: " in text and "'sd'" in text and "'std'" in text


def test_compare_tables__same_cells_other_bytes_is_a_difference(tmp_path):
    a = _run_folder(tmp_path / "a")
    b = _run_folder(tmp_path / "b", tables={"grid/table1.csv": TABLE1.replace("\n", "\r\n"),
                                            "table3/table3.csv": TABLE3})
    rc, text = _main(a, b)
    assert rc == 1 and "the same cells, different bytes" in text, text


def test_compare_tables__an_out_folder_means_its_newest_run(tmp_path):
    out = tmp_path / "reproduce"
    _run_folder(out, "2026-01-01_10-00-00", {"grid/table1.csv": TABLE1.replace("18.4", "99")})
    newest = _run_folder(out, "2026-01-02_10-00-00")
    (out / "2026-01-03_10-00-00").mkdir()  # a run that wrote no table yet is not a candidate
    rc, text = _main(out, newest)
    assert rc == 0, text
    assert f"before: {newest}" in text


def test_compare_tables__folders_without_tables_exit_2(tmp_path, capsys):
    run = _run_folder(tmp_path / "a")
    empty = tmp_path / "empty"
    (empty / "grid").mkdir(parents=True)
    (empty / "grid" / "table1.md").write_text("| not | csv |\n")
    assert _main(empty, run)[0] == 2
    assert "no CSV table" in capsys.readouterr().err
    assert _main(run, tmp_path / "absent")[0] == 2
    assert "not a folder" in capsys.readouterr().err


def test_compare_tables__runs_as_a_script(tmp_path):
    # Its exit code is what a shell or CI step sees; the script needs only the standard library.
    a = _run_folder(tmp_path / "a")
    b = tmp_path / "b"
    shutil.copytree(a, b)
    assert subprocess.run([sys.executable, SCRIPT, str(a), str(b)], capture_output=True).returncode == 0
    (b / "table3" / "table3.csv").write_text(TABLE3.replace("3.03683", "3.03684"))
    proc = subprocess.run([sys.executable, SCRIPT, str(a), str(b)], capture_output=True, text=True)
    assert proc.returncode == 1, proc.stdout
    assert "line 2 (method=Proposed, condition=10, metric=policy_loss_1e-2), column mean: 3.03683 -> 3.03684" \
        in proc.stdout
    assert subprocess.run([sys.executable, SCRIPT, str(a)], capture_output=True).returncode == 2


@pytest.mark.parametrize("value", ["0.925577", "20"])
def test_compare_tables__diff_cells_finds_exactly_the_changed_cell(value):
    before = list(compare_tables.csv.reader(io.StringIO(TABLE1)))
    after = [row[:] for row in before]
    col = before[1].index(value)
    after[1][col] = value + "1"
    lines = list(compare_tables.diff_cells(before, after))
    assert len(lines) == 1 and f"column {before[0][col]}: {value} -> {value}1" in lines[0]
