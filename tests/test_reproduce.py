"""``python -m jaxal.reproduce``: every part composed and run, and REPORT.md gathering their outputs."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

from jaxal import reproduce
from tests.conftest import REPO


def _fake_run(fail: str | None = None, aheads: list | None = None):
    """A stand-in for ``jaxal.cli.run`` that writes what a part writes, in no time (and keeps the compile-ahead
    object each part is given in ``aheads``)."""

    def run(cfg, out_dir, ahead=None):
        if aheads is not None:
            aheads.append(ahead)
        name = cfg.domain.name + ("_t3" if cfg.experiment.name == "table3" else "")
        if name == fail:
            raise RuntimeError(f"boom in {name}")
        with open(os.path.join(out_dir, f"table_{name}.md"), "w") as fh:
            fh.write(f"**Table of {name}**\n\n| | c |\n|---|---|\n| Proposed (mean) | 1.00 |\n")
        with open(os.path.join(out_dir, f"table_{name}.csv"), "w") as fh:
            if name == "grid3d2d":  # a table shown beside the paper's (jaxal.report.with_paper's columns)
                fh.write("method,condition,metric,mean,sd,n,paper_table,paper_mean,paper_sd,paper_n,verdict,"
                         'paper_source\nProposed,"(7,7,7)",policy_loss_1e-2,1,0.5,20,I,1.62,0.73,20,within,s\n'
                         'Proposed,"(12,12,3)",policy_loss_1e-2,3,0.5,20,I,1.45,0.64,20,outside,s\n')
            else:
                fh.write("method,condition,metric,mean,sd,n\n")
        with open(os.path.join(out_dir, f"fig_{name}.png"), "wb") as fh:
            fh.write(b"\x89PNG\r\n\x1a\n")
        results = {"settings": {"domain": {"name": cfg.domain.name}, "reirl": {"n_iters": cfg.reirl.n_iters}},
                   "timing": {"compile_s": 1.5, "run_s": 0.5}, "batch_shape": [1, 1, 1, 2],
                   "batch_axes": ["condition", "method", "sweep", "repetition"], "summary": {"lscde_fallbacks": 0,
                   "reirl_iters": {"median": 60.0, "max": 60}, "reirl_stop_reasons": {"cap": 2, "gradient": 0,
                                                                                      "direction": 0}}}
        with open(os.path.join(out_dir, "results.json"), "w") as fh:
            json.dump(results, fh)
        return results

    return run


def _report(out) -> tuple[str, str]:
    (root,) = [os.path.join(out, d) for d in os.listdir(out)]
    with open(os.path.join(root, "REPORT.md")) as fh:
        return root, fh.read()


def _links(text: str) -> list[str]:
    return [m for m in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text) if not m.startswith("http")]


def test_reproduce__report_gathers_every_part(tmp_path, monkeypatch):
    from jaxal import cli

    given, ahead = [], []
    monkeypatch.setattr(cli, "run", _fake_run(aheads=given))
    monkeypatch.setattr(reproduce, "compile_next", lambda part, quick, extra, owner: ahead.append((part.name, owner)))
    assert reproduce.main(["--out", str(tmp_path)]) == 0
    root, text = _report(tmp_path)
    # The paper's parts, and only they, by default; each compiles the next one while it runs, into one
    # CompileAhead that every part's run is given.
    paper_parts = [p for p in reproduce.PARTS if p.paper]
    assert [p.name for p in paper_parts] == ["grid", "table3", "linkarms", "mc2pendulum"]
    assert [name for name, _ in ahead] == [p.name for p in paper_parts][1:]
    owners = {id(o) for _, o in ahead} | {id(o) for o in given}
    assert len(owners) == 1 and given[0] is not None and len(given) == len(paper_parts)
    assert "## table3_ot" not in text
    for part in paper_parts:
        assert f"## {part.name}: {part.title}" in text
        assert os.path.isfile(os.path.join(root, part.name, "config.yaml"))  # the resolved composition
    for name in ("grid3d2d", "grid3d2d_t3", "linkarms", "mc2pendulum"):
        assert f"**Table of {name}**" in text and "![" in text and f"fig_{name}.png)" in text
    # The paper's settings: table3 is composed with experiment=table3, and nothing is shrunk.
    assert "`python -m jaxal domain=grid3d2d experiment=table3`" in text
    assert "reirl.n_iters=1000" in text and "Quick mode" not in text
    for needle in ("Reproduction notes", "jax 0.10.2", "Load average", "Device: cpu", "compile s", "All parts ran"):
        assert needle in text, needle
    for link in _links(text):  # every relative link points at a file that exists
        assert os.path.exists(os.path.normpath(os.path.join(root, link))), link
    # The paper beside jaxal, at the top: one summary line per table that has paper cells.
    beside = text.split("## jaxal beside the paper", 1)[1].split("## Machine", 1)[0]
    assert "- [grid](#grid) `table_grid3d2d.csv`: Table I: Proposed 1/2 cells within the paper's band." in beside
    assert "table_linkarms" not in beside  # no paper columns there
    # Diagnostics in words, not bare keys.
    assert "- 0: demonstration samples with no LSCDE kernel mass near them" in text
    assert "- REIRL (the reward estimator) ran a median of 60 iterations (max 60); of its runs, 2 ran up to" in text
    assert "diagnostics: lscde_fallbacks" not in text


def test_reproduce__a_failed_part_is_reported_and_the_others_still_run(tmp_path, monkeypatch):
    from jaxal import cli

    monkeypatch.setattr(cli, "run", _fake_run(fail="linkarms"))
    monkeypatch.setattr(reproduce, "compile_next", lambda part, quick, extra, owner: None)  # no compile: a fake run
    assert reproduce.main(["--out", str(tmp_path), "--quick", "--only", "linkarms,mc2pendulum"]) == 1
    _, text = _report(tmp_path)
    assert "1 part(s) failed: linkarms" in text and "RuntimeError: boom in linkarms" in text
    assert "**Table of mc2pendulum**" in text and "Quick mode" in text
    assert "reirl.n_iters=10" in text  # --quick's tiny sizes


def test_reproduce__the_extended_table3_runs_when_named(tmp_path, monkeypatch):
    from jaxal import cli

    seen = []

    def run(cfg, out_dir, ahead=None):
        seen.append((cfg.experiment.name, list(cfg.experiment.methods), cfg.alignment.kind,
                     list(cfg.experiment.sweep.n_unpaired)))
        return _fake_run()(cfg, out_dir, ahead)

    monkeypatch.setattr(cli, "run", run)
    monkeypatch.setattr(reproduce, "compile_next", lambda part, quick, extra, owner: None)
    assert reproduce.main(["--out", str(tmp_path), "--only", "table3_ot"]) == 0
    assert seen == [("table3_ot", ["Proposed", "Proposed (OT)"], "fgw", [0, 200, 500])]
    _, text = _report(tmp_path)
    assert "## table3_ot: Beyond the paper" in text and "docs/alignment.md" in text
    assert "`python -m jaxal domain=grid3d2d experiment=table3_ot`" in text


def test_reproduce__unknown_part_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as err:
        reproduce.main(["--only", "grid,tables"])
    assert err.value.code == 2 and "tables" in capsys.readouterr().err


def test_reproduce__quick_grid_runs_for_real(tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    cmd = [sys.executable, "-m", "jaxal.reproduce", "--quick", "--only", "grid", "--out", str(tmp_path)]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "[reproduce] (1/1) grid: ok in" in proc.stdout
    root, text = _report(tmp_path)
    assert "**Table I: policy loss L [1e-2]**" in text and "**Table II: terminal state" in text
    assert "No table of this run has a cell with a paper value" in text  # quick sizes are not the paper's task
    assert "](grid/fig2_reward.png)" in text and os.path.getsize(os.path.join(root, "grid", "fig2_reward.png")) > 1000
    with open(os.path.join(root, "grid", "results.json")) as fh:
        assert json.load(fh)["batch_shape"] == [3, 6, 1, 2]
