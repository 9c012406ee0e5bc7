"""A run's outputs beyond the tables: per_repetition.csv, a sweep's own columns, artifacts.npz and load_run, the
git revision, collect's per-repetition table, and figures (format, permissions, the caller's backend).

No batch runs here (the end-to-end checks are in tests/test_results_schema.py and tests/test_sweep.py).
"""

from __future__ import annotations

import csv
import io
import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from jaxal import artifacts, collect, machine, report, runner
from tests.conftest import REPO


def _csv(text: str) -> list[dict]:
    return list(csv.DictReader(io.StringIO(text)))


def test_per_repetition_csv__one_row_per_condition_method_sweep_repetition_metric():
    rng = np.random.default_rng(0)
    loss = rng.normal(size=(2, 3, 2, 4)).astype(np.float32)  # [C, M, n_sweep, R]
    flag = loss > 0
    include = np.array([[True, True, False], [True, True, True]])  # (cond a, method Optimal) has no meaning
    text = report.per_repetition_csv({"loss": loss, "flag": flag}, ["a", "b"], ["P", "L", "Optimal"], [10, 20],
                                     include)
    rows = _csv(text)
    assert tuple(rows[0]) == report.PER_REPETITION_HEADER
    assert len(rows) == 5 * 2 * 4 * 2  # 5 included (condition, method) x 2 sweep points x 4 reps x 2 metrics
    assert not [r for r in rows if r["condition"] == "a" and r["method"] == "Optimal"]
    for r in rows:
        ci, mi = ["a", "b"].index(r["condition"]), ["P", "L", "Optimal"].index(r["method"])
        si, rep = [10, 20].index(int(r["n_paired"])), int(r["repetition"])
        want = (loss if r["metric"] == "loss" else flag)[ci, mi, si, rep]
        assert float(r["value"]) == float(want), r  # exact: a float32 value reads back as itself
    assert {r["value"] for r in rows if r["metric"] == "flag"} == {"0", "1"}


def test_per_repetition_csv__non_finite_values_read_back():
    rows = _csv(report.per_repetition_csv({"x": np.array([np.nan, np.inf]).reshape(1, 1, 1, 2)}, ["c"], ["m"], [5]))
    assert np.isnan(float(rows[0]["value"])) and float(rows[1]["value"]) == np.inf


def test_tables__a_sweep_gives_its_variables_their_own_columns_and_the_header_is_unchanged_without():
    metrics = {"loss": np.arange(2 * 1 * 3, dtype=np.float64).reshape(2, 1, 3)}  # [C' = goal x sweep, M, R]
    plain = report.rows_to_csv(report.long_rows(metrics, ["P"], ["g 10", "g 20"], ["loss"]))
    assert plain.splitlines()[0] == ",".join(report.CSV_HEADER)
    columns = [{"condition_label": "g", "n_paired": 10}, {"condition_label": "g", "n_paired": 20}]
    swept = report.rows_to_csv(report.long_rows(metrics, ["P"], ["g 10", "g 20"], ["loss"], columns=columns))
    rows = _csv(swept)
    assert list(rows[0]) == [*report.CSV_HEADER, "condition_label", "n_paired"]
    assert [(r["condition"], r["condition_label"], r["n_paired"]) for r in rows] == [("g 10", "g", "10"),
                                                                                   ("g 20", "g", "20")]
    # the existing columns are those of the run without the extra ones
    assert [ln.split(",")[:6] for ln in swept.splitlines()[1:]] == [ln.split(",") for ln in plain.splitlines()[1:]]


def _synthetic_run(path, n_c=2, n_m=2, n_s=3, n_r=2):
    """A results.json whose per-repetition values encode their own indices, and an artifacts.npz."""
    conds, methods, sweep = [f"g{c}" for c in range(n_c)], [f"m{m}" for m in range(n_m)], [5 * (s + 1) for s in
                                                                                          range(n_s)]
    labels = [f"{c} n_paired={n}" for c in conds for n in sweep]
    per_rep = {labels[c * n_s + s]: {methods[m]: {"code": [1000 * c + 100 * m + 10 * s + r for r in range(n_r)],
                                                  "gap": [None] * n_r}
                                     for m in range(n_m)} for c in range(n_c) for s in range(n_s)}
    theta = np.arange(n_c * n_m * n_s * n_r * 3, dtype=np.float32).reshape(n_c, n_m, n_s, n_r, 3)
    arrays = {"theta": theta, "model_alpha": np.ones((n_s, n_r, 4), np.float32), "extra": np.zeros((n_c, n_m))}
    results = {"schema_version": artifacts.schema_version(), "settings": {"domain": {"name": "toy"}},
               "conditions": labels, "methods": methods,
               "batch_axes": list(artifacts.BATCH_AXES),
               "batch_coords": {"condition": conds, "method": methods, "sweep": sweep, "repetition": list(range(n_r))},
               "per_repetition": per_rep, "artifacts": artifacts.describe(arrays)}
    os.makedirs(path, exist_ok=True)
    report.write_json(os.path.join(path, "results.json"), results)
    artifacts.write(str(path), arrays)
    return theta


def test_load_run__metrics_come_back_in_batch_layout_with_their_labels(tmp_path):
    theta = _synthetic_run(tmp_path)
    run = artifacts.load_run(tmp_path)
    assert run.axes == artifacts.BATCH_AXES and run.coords["sweep"] == [5, 10, 15]
    code = run.metrics["code"]
    assert code.shape == (2, 2, 3, 2)
    c, m, s, r = np.meshgrid(*[np.arange(n) for n in code.shape], indexing="ij")
    np.testing.assert_array_equal(code, 1000 * c + 100 * m + 10 * s + r)  # each value at its own index
    assert np.isnan(run.metrics["gap"]).all()  # null in results.json -> NaN
    np.testing.assert_array_equal(run.artifacts["theta"], theta)
    assert run.artifacts["theta"].dtype == np.float32
    assert run.artifact_axes["theta"] == ("condition", "method", "sweep", "repetition", "feature")
    assert run.artifact_axes["model_alpha"] == ("sweep", "repetition", "kernel")
    assert run.artifact_axes["extra"] == ("condition", "method")
    assert run.settings == {"domain": {"name": "toy"}}


def test_load_run__is_the_package_level_loader():
    import jaxal

    assert jaxal.load_run is artifacts.load_run and "load_run" in jaxal.__all__


def test_artifacts__written_atomically_with_the_umask_mode(tmp_path):
    old = os.umask(0o022)
    try:
        artifacts.write(str(tmp_path), {"a": np.zeros(3)})
    finally:
        os.umask(old)
    assert os.stat(tmp_path / artifacts.ARTIFACTS_NAME).st_mode & 0o777 == 0o644
    assert sorted(os.listdir(tmp_path)) == [artifacts.ARTIFACTS_NAME]  # no temporary file left


def test_axes_of__names_unknown_trailing_axes():
    assert artifacts.axes_of("R_hat", 5) == ["condition", "method", "sweep", "repetition", "state"]
    assert artifacts.axes_of("model_u", 4) == ["sweep", "repetition", "kernel", "expert_dim"]
    assert artifacts.axes_of("model_sigma", 2) == ["sweep", "repetition"]
    assert artifacts.axes_of("dpg_new", 6) == ["condition", "method", "sweep", "repetition", "dim4", "dim5"]


def test_git_revision__the_checkout_commit_and_none_outside_one(tmp_path, monkeypatch):
    commit, dirty = machine.git_revision()
    head = subprocess.run(["git", "-C", REPO, "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0:
        assert commit == head.stdout.strip() and re.fullmatch("[0-9a-f]{40}", commit) and isinstance(dirty, bool)
        short, _ = machine.git_revision(REPO, short=True)
        assert short is not None and commit.startswith(short) and len(short) < len(commit)
        assert runner.environment()["git_commit"] == commit
    monkeypatch.setattr(machine.paths, "CHECKOUT_DIR", str(tmp_path))  # a folder that is no repository
    assert machine.git_revision() == (None, None)
    assert machine.git_revision(str(tmp_path), short=True) == (None, None)
    monkeypatch.setattr(machine.paths, "CHECKOUT_DIR", None)  # an installed package
    assert machine.git_revision() == (None, None)
    assert runner.environment()["git_commit"] is None


def _job(root, name, seed, rows):
    job = root / name
    (job / ".hydra").mkdir(parents=True)
    _synthetic_run(job)  # results.json: the job finished
    (job / ".hydra" / "overrides.yaml").write_text(f"- experiment.seed={seed}\n")
    (job / "table3.csv").write_text(",".join([*report.CSV_HEADER, "condition_label", "n_paired"]) + "\n"
                                    + "P,6,loss,1,0,2,g,6\n")
    lines = [",".join(report.PER_REPETITION_HEADER)] + [",".join(map(str, r)) for r in rows]
    (job / report.PER_REPETITION_NAME).write_text("\n".join(lines) + "\n")


def test_collect__stacks_the_per_repetition_rows_and_keeps_the_sweep_columns(tmp_path):
    _job(tmp_path, "0", 0, [("g", "P", 6, 0, "loss", 0.5), ("g", "P", 6, 1, "loss", 0.25)])
    _job(tmp_path, "1", 3, [("g", "P", 6, 0, "loss", 1.5)])
    assert collect.main([str(tmp_path)]) == 0
    with open(tmp_path / "collected_per_repetition.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["job", "experiment.seed", *report.PER_REPETITION_HEADER]
    assert [(r["job"], r["experiment.seed"], r["repetition"], r["value"]) for r in rows] == [
        ("0", "0", "0", "0.5"), ("0", "0", "1", "0.25"), ("1", "3", "0", "1.5")]
    with open(tmp_path / collect.DEFAULT_NAME, newline="") as fh:
        tables = list(csv.DictReader(fh))
    assert [(r["job"], r["condition_label"], r["n_paired"]) for r in tables] == [("0", "g", "6"), ("1", "g", "6")]
    out = tmp_path / "elsewhere.csv"
    assert collect.main([str(tmp_path), "-o", str(out)]) == 0
    assert (tmp_path / "elsewhere_per_repetition.csv").read_text() == (
        tmp_path / "collected_per_repetition.csv").read_text()


@pytest.mark.parametrize("fmt, magic", [("png", b"\x89PNG"), ("pdf", b"%PDF"), ("svg", b"<?xml")])
def test_figures__the_format_of_the_extension_and_the_umask_mode_without_touching_the_backend(tmp_path, fmt,
                                                                                               magic):
    import matplotlib

    from jaxal.domains import linkarms

    before = matplotlib.get_backend()
    rng = np.random.default_rng(0)
    old = os.umask(0o022)
    try:
        linkarms.plot_pairs(str(tmp_path / f"pairs.{fmt}"), (rng.normal(size=(6, 4)), rng.normal(size=(6, 6))))
        linkarms.plot_postures(str(tmp_path / f"postures.{fmt}"), np.zeros(2), np.zeros(3), np.ones(3))
    finally:
        os.umask(old)
    for name in (f"pairs.{fmt}", f"postures.{fmt}"):
        path = tmp_path / name
        assert path.read_bytes()[: len(magic)] == magic, name
        assert os.stat(path).st_mode & 0o777 == 0o644, name
    assert sorted(os.listdir(tmp_path)) == [f"pairs.{fmt}", f"postures.{fmt}"]
    assert matplotlib.get_backend() == before
    if "matplotlib.pyplot" in sys.modules:  # nothing left in pyplot's list of open figures
        assert sys.modules["matplotlib.pyplot"].get_fignums() == []


def test_figures__a_notebook_backend_is_left_alone(tmp_path):
    """With another backend selected (as a notebook does), drawing jaxal's figures keeps it."""
    probe = ("import matplotlib; matplotlib.use('svg'); import numpy as np; from jaxal.domains import linkarms; "
             f"linkarms.plot_postures({str(tmp_path / 'p.png')!r}, np.zeros(2), np.zeros(3), np.ones(3)); "
             "print(matplotlib.get_backend())")
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=REPO)
    out = subprocess.run([sys.executable, "-c", probe], cwd=REPO, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "svg" and (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"


def test_results_schema_file__is_valid_json_naming_the_runner_keys():
    schema = artifacts.results_schema()
    assert schema["required"] == list(runner.RESULT_KEYS) == list(schema["properties"])
    assert schema["properties"]["schema_version"] == {"const": runner.SCHEMA_VERSION}
    assert schema["properties"]["batch_axes"] == {"const": list(runner.BATCH_AXES)}
    json.dumps(schema)
