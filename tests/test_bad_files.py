"""Files that are missing, truncated, foreign or from a newer jaxal: ``load_run`` raises one ``RunFileError`` and
``python -m jaxal.collect`` prints one line and exits 2, each naming the file and what is wrong. And collect over a
mixed multirun: every domain's tables (a plug-in's not named ``table*``), every per_repetition.csv, the skipped
jobs named with their reason, exit 1 only when nothing could be collected.

No batch runs here: the run folders are written with the runner's own writers (``report``, ``artifacts``).
"""

from __future__ import annotations

import csv
import json
import os
import pickle
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from jaxal import artifacts, cli, collect, config, report
from jaxal.artifacts import RunFileError
from tests.conftest import REPO, tiny_grid_dict
from tests.test_outputs import _synthetic_run

EXAMPLE = os.path.join(REPO, "examples", "jaxal-example-domain")


# ---------------------------------------------------------------------------------------------------------
# load_run


def _rewrite_json(path, change):
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def _truncate(path, keep=0.5):
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def _foreign_npz(run):
    np.savez(run / artifacts.ARTIFACTS_NAME, weights=np.zeros(3))


def _wrong_shape_npz(run):
    with np.load(run / artifacts.ARTIFACTS_NAME) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["theta"] = arrays["theta"][:1]
    np.savez(run / artifacts.ARTIFACTS_NAME, **arrays)


def _npy_as_npz(run):
    with open(run / artifacts.ARTIFACTS_NAME, "wb") as fh:
        np.save(fh, np.zeros(3))


def _damaged_member(run):
    """A zip whose directory is intact but whose theta member's compressed bytes are not."""
    path = run / artifacts.ARTIFACTS_NAME
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("theta.npy")
        offset = info.header_offset + 30 + len(info.filename) + len(info.extra)
    data = bytearray(path.read_bytes())
    data[offset + 8: offset + 40] = b"\xff" * 32
    path.write_bytes(bytes(data))


RESULTS, NPZ = artifacts.RESULTS_NAME, artifacts.ARTIFACTS_NAME
# (case, how the run folder is spoiled, the file the line names (None: the folder), words the line must hold)
LOAD_CASES = [
    ("missing folder", lambda run: os.rename(run, str(run) + "-gone"), None, "no such directory"),
    ("a file, not a folder", lambda run: (run / "x").write_text(""), "x", "not a directory"),
    ("no results.json", lambda run: os.remove(run / RESULTS), RESULTS, "missing"),
    ("truncated results.json", lambda run: _truncate(run / RESULTS), RESULTS, "not valid JSON, truncated?"),
    ("empty results.json", lambda run: (run / RESULTS).write_text(""), RESULTS, "not valid JSON"),
    ("binary results.json", lambda run: (run / RESULTS).write_bytes(b"\xff\xfe\x00\x81"), RESULTS,
     "cannot be read"),
    ("foreign results.json", lambda run: (run / RESULTS).write_text('{"name": "a", "loss": 1}'), RESULTS,
     "not a jaxal results file (no schema_version)"),
    ("a JSON list", lambda run: (run / RESULTS).write_text("[1, 2]"), RESULTS, "not a jaxal results file"),
    ("schema from the future", lambda run: _rewrite_json(
        run / RESULTS, lambda d: d.update(schema_version=artifacts.schema_version() + 1)), RESULTS,
     f"schema_version {artifacts.schema_version() + 1} is newer than this jaxal"),
    ("schema version not a number", lambda run: _rewrite_json(
        run / RESULTS, lambda d: d.update(schema_version="1")), RESULTS, "schema_version '1' is not one jaxal"),
    ("results.json without per_repetition", lambda run: _rewrite_json(
        run / RESULTS, lambda d: d.pop("per_repetition")), RESULTS, "not a complete jaxal results file: no "
     "per_repetition"),
    ("per_repetition of other conditions", lambda run: _rewrite_json(
        run / RESULTS, lambda d: d.update(conditions=["x"] * len(d["conditions"]))), RESULTS,
     "per_repetition does not match"),
    ("no artifacts.npz", lambda run: os.remove(run / NPZ), NPZ, "missing (results.json names it)"),
    ("truncated artifacts.npz", lambda run: _truncate(run / NPZ), NPZ, "not a NumPy .npz file, truncated?"),
    ("text as artifacts.npz", lambda run: (run / NPZ).write_text("theta = 1\n"), NPZ, "not a NumPy .npz file"),
    ("foreign artifacts.npz", _foreign_npz, NPZ, "has no theta, model_alpha, extra, which results.json declares"),
    ("another run's artifacts.npz", _wrong_shape_npz, NPZ, "theta has shape [1, 2, 3, 2, 3], results.json "
     "declares [2, 2, 3, 2, 3]"),
    ("one .npy array", _npy_as_npz, NPZ, "one .npy array, not an .npz"),
    ("damaged array", _damaged_member, NPZ, "an array cannot be read"),
]


@pytest.mark.parametrize("case, spoil, name, words", LOAD_CASES, ids=[c[0] for c in LOAD_CASES])
def test_load_run__a_bad_file_is_one_line_naming_it(tmp_path, case, spoil, name, words):
    run = tmp_path / "run"
    _synthetic_run(run)
    artifacts.load_run(run)  # the run as written reads back
    spoil(run)
    target = run / name if name == "x" else run
    with pytest.raises(RunFileError) as err:
        artifacts.load_run(target)
    line = str(err.value)
    want = str(target if name in (None, "x") else run / name)
    assert line.startswith(f"{want}: ") and err.value.path == want, line
    assert words in err.value.problem and "\n" not in line, line
    assert isinstance(err.value, ValueError) and err.value.__cause__ is None  # no chained raw traceback


def test_run_file_error__pickles_and_is_the_package_level_type():
    import jaxal

    err = pickle.loads(pickle.dumps(RunFileError("/r/results.json", "not valid JSON")))
    assert (err.path, err.problem, str(err)) == ("/r/results.json", "not valid JSON",
                                                 "/r/results.json: not valid JSON")
    assert jaxal.RunFileError is RunFileError and "RunFileError" in jaxal.__all__


def test_schema_version__is_the_one_the_runner_writes():
    from jaxal import runner

    assert artifacts.schema_version() == runner.SCHEMA_VERSION


# ---------------------------------------------------------------------------------------------------------
# Run folders as a multirun writes them (the runner's writers, small synthetic metrics)


def _metrics(names, n_c, n_m, n_s=1, n_r=2, seed=0):
    rng = np.random.default_rng(seed)
    return {name: rng.normal(size=(n_c, n_m, n_s, n_r)) for name in names}


def _results(domain, conditions, methods, sweep=(20,), n_r=2):
    return {"schema_version": artifacts.schema_version(), "domain": domain, "settings": {"domain": {"name": domain}},
            "conditions": list(conditions), "methods": list(methods), "batch_axes": list(artifacts.BATCH_AXES),
            "batch_coords": {"condition": list(conditions), "method": list(methods), "sweep": list(sweep),
                             "repetition": list(range(n_r))},
            "per_repetition": {}, "artifacts": artifacts.describe({})}


def _write_job(folder, overrides, domain, specs, conditions, methods, seed=0):
    """A finished job: .hydra/overrides.yaml, one table per TableSpec (``report.write_table``: CSV and Markdown),
    per_repetition.csv and results.json, as ``runner.run`` writes them."""
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    names = [m for spec in specs for m in spec.metrics] or ["loss"]  # a domain without tables has metrics too
    metrics = _metrics(names, len(conditions), len(methods), seed=seed)
    flat = {k: v[:, :, 0] for k, v in metrics.items()}  # no sweep: [C, M, R]
    for spec in specs:
        rows = report.long_rows(flat, methods, conditions, spec.metrics)
        report.write_table(str(folder), spec.name, rows, spec.title, spec.labels, spec.digits)
    report.atomic_write(str(folder / report.PER_REPETITION_NAME),
                        report.per_repetition_csv(metrics, conditions, methods, [20]))
    report.write_json(str(folder / RESULTS), _results(domain, conditions, methods))
    return metrics


def _failed_job(folder, overrides, line):
    (folder / ".hydra").mkdir(parents=True)
    (folder / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    (folder / cli.ERROR_FILE).write_text(line + "\n")


def _grid_specs():
    from jaxal.domains import grid3d2d

    return grid3d2d.tables(config.load(tiny_grid_dict()))


def _corridor_specs(monkeypatch):
    """The example plug-in's own TableSpecs (its table is ``corridor``), from its source (not installed)."""
    monkeypatch.syspath_prepend(EXAMPLE)
    from jaxal_example_domain import corridor

    return corridor.tables(None)


def _read(path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture
def mixed(tmp_path, monkeypatch):
    """A multirun over a built-in domain and a plug-in: two finished jobs, one failed, one still running."""
    root = tmp_path / "multirun"
    grid, corridor = _grid_specs(), _corridor_specs(monkeypatch)
    assert not any(s.name.startswith("table") for s in corridor)  # the case the name filter used to drop
    _write_job(root / "0", ["domain=grid3d2d", "experiment.seed=0"], "grid3d2d", grid, ["(3,3,3)", "(4,4,1)"],
               ["Proposed", "Random"], seed=0)
    _write_job(root / "1", ["domain=corridor", "experiment.seed=0"], "corridor", corridor, ["left", "right"],
               ["Proposed", "Random"], seed=1)
    _failed_job(root / "2", ["domain=corridor", "experiment.seed=1"],
                "invalid config: experiment.n_reps=0: an integer >= 1")
    (root / "3" / ".hydra").mkdir(parents=True)  # started, no results.json yet
    (root / "multirun.yaml").write_text("hydra: {}\n")
    return root, grid, corridor


def test_collect__a_mixed_multirun_gathers_every_domains_tables_and_names_the_skipped_jobs(mixed, capsys):
    root, grid, corridor = mixed
    assert collect.main([str(root)]) == 0
    out = capsys.readouterr()
    assert out.err == ""
    skipped = [ln for ln in out.out.splitlines() if "skipped" in ln]
    assert skipped == ["[collect] skipped 2: failed: invalid config: experiment.n_reps=0: an integer >= 1",
                       "[collect] skipped 3: did not finish: no results.json (still running, or stopped early)"]
    rows = _read(root / collect.DEFAULT_NAME)
    tables = {(r["job"], r["domain"], r["table"]) for r in rows}
    assert tables == {("0", "grid3d2d", s.name) for s in grid} | {("1", "corridor", s.name) for s in corridor}
    # every row of every job's table, as the job wrote it
    for job, specs in (("0", grid), ("1", corridor)):
        for spec in specs:
            want = _read(root / job / f"{spec.name}.csv")
            got = [{k: r[k] for k in report.CSV_HEADER} for r in rows if r["job"] == job and r["table"] == spec.name]
            assert got == want and want, (job, spec.name)
    tidy = _read(root / "collected_per_repetition.csv")
    assert list(tidy[0]) == ["job", "domain", "experiment.seed", *report.PER_REPETITION_HEADER]
    for job in ("0", "1"):
        want = _read(root / job / report.PER_REPETITION_NAME)
        assert [{k: r[k] for k in report.PER_REPETITION_HEADER} for r in tidy if r["job"] == job] == want
    assert {r["metric"] for r in tidy if r["job"] == "1"} == set(corridor[0].metrics)


def test_collect__nothing_to_collect_is_exit_1_with_one_line(tmp_path, capsys):
    _failed_job(tmp_path / "0", ["experiment.seed=0"], "invalid config: experiment.n_reps=0: an integer >= 1")
    (tmp_path / "1" / ".hydra").mkdir(parents=True)
    assert collect.main([str(tmp_path)]) == collect.EXIT_NOTHING
    err = capsys.readouterr().err.splitlines()
    assert err == [f"jaxal.collect: error: nothing to collect under {str(tmp_path)!r}: 2 job(s) skipped (listed "
                   "above), none finished"]
    assert not (tmp_path / collect.DEFAULT_NAME).exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert collect.main([str(empty)]) == collect.EXIT_NOTHING
    assert "no run directory" in capsys.readouterr().err


def test_collect__a_job_with_only_its_per_repetition_rows_still_counts(tmp_path, capsys):
    _write_job(tmp_path / "0", ["experiment.seed=0"], "grid3d2d", [], ["(3,3,3)"], ["Proposed"])
    assert collect.main([str(tmp_path)]) == 0
    assert not (tmp_path / collect.DEFAULT_NAME).exists() and (tmp_path / "collected_per_repetition.csv").exists()


def test_collect__jobs_in_natural_order_named_folders_after_numbers(tmp_path):
    for name in ("10", "2", "extra"):
        _write_job(tmp_path / name, [f"experiment.seed={len(name)}"], "grid3d2d", _grid_specs(), ["(3,3,3)"],
                   ["Proposed"])
    assert collect.main([str(tmp_path)]) == 0
    jobs = [r["job"] for r in _read(tmp_path / collect.DEFAULT_NAME)]
    assert list(dict.fromkeys(jobs)) == ["2", "10", "extra"]


def _table_without(folder, column):
    path = folder / "table1.csv"
    rows = _read(path)
    keep = [c for c in rows[0] if c != column]
    path.write_text(",".join(keep) + "\n" + "".join(",".join(r[c] for c in keep) + "\n" for r in rows))


def _truncate_csv(path):
    text = path.read_text()
    path.write_text(text[: text.index("\n", len(text) // 2) + 4])  # a row cut after a few characters


# (case, how job 0 is spoiled, the file the line names, words the line must hold)
COLLECT_CASES = [
    ("missing folder", None, "nope", "no such directory"),
    ("truncated results.json", lambda job: _truncate(job / RESULTS), RESULTS, "not valid JSON, truncated?"),
    ("foreign results.json", lambda job: (job / RESULTS).write_text('{"rows": []}'), RESULTS,
     "not a jaxal results file"),
    ("schema from the future", lambda job: _rewrite_json(
        job / RESULTS, lambda d: d.update(schema_version=artifacts.schema_version() + 1)), RESULTS, "is newer"),
    ("a table without its sd column", lambda job: _table_without(job, "sd"), "table1.csv",
     "no column sd (a jaxal table has method,condition,metric,mean,sd,n)"),
    ("per_repetition.csv without value", lambda job: (job / report.PER_REPETITION_NAME).write_text(
        "condition,method,n_paired,repetition,metric\nc,m,20,0,loss\n"), report.PER_REPETITION_NAME,
     "no column value"),
    ("an empty per_repetition.csv", lambda job: (job / report.PER_REPETITION_NAME).write_text(""),
     report.PER_REPETITION_NAME, "empty: no header"),
    ("a truncated per_repetition.csv", lambda job: _truncate_csv(job / report.PER_REPETITION_NAME),
     report.PER_REPETITION_NAME, "fields, the header 6: truncated?"),
    ("a binary table", lambda job: (job / "table1.csv").write_bytes(b"\x89PNG\xff\xfe"), "table1.csv",
     "cannot be read as CSV"),
    ("truncated overrides.yaml", lambda job: (job / ".hydra" / "overrides.yaml").write_text("- [a, b\n"),
     os.path.join(".hydra", "overrides.yaml"), "not readable YAML"),
]


@pytest.mark.parametrize("case, spoil, name, words", COLLECT_CASES, ids=[c[0] for c in COLLECT_CASES])
def test_collect__a_bad_file_is_exit_2_and_one_line_naming_it(tmp_path, capsys, case, spoil, name, words):
    _write_job(tmp_path / "0", ["experiment.seed=0"], "grid3d2d", _grid_specs(), ["(3,3,3)"], ["Proposed"])
    _write_job(tmp_path / "1", ["experiment.seed=1"], "grid3d2d", _grid_specs(), ["(3,3,3)"], ["Proposed"])
    if spoil is None:
        target, root = tmp_path / name, tmp_path / name
    else:
        spoil(tmp_path / "0")
        target, root = tmp_path / "0" / name, tmp_path
    assert collect.main([str(root)]) == collect.EXIT_BAD_FILE
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"jaxal.collect: error: {target}: "), err
    assert words in err[0], err
    assert not (tmp_path / collect.DEFAULT_NAME).exists()  # nothing written half


def test_collect__the_cli_prints_no_traceback_and_a_complete_help(tmp_path):
    _write_job(tmp_path / "0", ["experiment.seed=0"], "grid3d2d", _grid_specs(), ["(3,3,3)"], ["Proposed"])
    _truncate(tmp_path / "0" / RESULTS)
    env = dict(os.environ, PYTHONPATH=REPO)
    bad = subprocess.run([sys.executable, "-m", "jaxal.collect", str(tmp_path)], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stdout == "", bad.stderr
    assert bad.stderr.splitlines() == [f"jaxal.collect: error: {tmp_path / '0' / RESULTS}: not valid JSON, "
                                       f"truncated? ({_json_error(tmp_path / '0' / RESULTS)})"]
    helped = subprocess.run([sys.executable, "-m", "jaxal.collect", "--help"], cwd=REPO, env=env,
                            capture_output=True, text=True, timeout=120)
    assert helped.returncode == 0
    text = " ".join(helped.stdout.split())
    for words in ("every finished job's tables into one long CSV", "whatever the name", "are skipped and listed "
                  "with the reason", "collected_per_repetition.csv", "exit status:", "1 nothing could be collected",
                  "2 the folder does not exist", "-o OUTPUT", "python -m jaxal.collect multirun/"):
        assert words in text, words
    description = collect.DESCRIPTION.split("\n\n")
    assert all(p.rstrip().endswith(".") for p in description), description  # every paragraph a whole sentence


def _json_error(path) -> str:
    try:
        json.loads(path.read_text())
    except ValueError as err:
        return str(err)
    raise AssertionError("the file parses")


def test_collect__no_jax_import():
    probe = "import sys, jaxal.collect; print('jax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", probe], cwd=REPO, env=dict(os.environ, PYTHONPATH=REPO),
                         capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "False", out.stderr


def test_collect__the_error_file_is_the_clis():
    assert collect.ERROR_FILE == cli.ERROR_FILE
