"""Outputs are written atomically, and Ctrl-C ends a run at once with a short message and exit code 130.

A failure injected into the writer (the rename, or the file write half-way) leaves the previous complete file or
none, and no temporary file; a writer killed with SIGKILL at random moments leaves only complete files under their
real names; SIGINT during the build or during the batch's compilation ends the run within seconds.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from jaxal import report
from tests.conftest import REPO, TINY_GRID

ROWS = [dict(method="Proposed", condition=f"c{i}", metric="policy_loss_1e-2", mean=0.1 * i, sd=0.01, n=20)
        for i in range(2000)]


def _temporaries(folder) -> list[str]:
    return [f for f in os.listdir(folder) if f.startswith(".tmp-")]


def test_atomic_write__failed_rename_keeps_the_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "results.json"
    report.write_json(str(path), {"version": 1})

    def broken_replace(src, dst):
        raise OSError("disk full (injected)")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="injected"):
        report.write_json(str(path), {"version": 2, "big": list(range(10000))})
    assert json.loads(path.read_text()) == {"version": 1}
    assert _temporaries(tmp_path) == []


class _HalfWriter:
    """A file object that writes half of what it is given, then fails (a crash in the middle of the write)."""

    def __init__(self, fh):
        self.fh = fh

    def write(self, data):
        self.fh.write(data[: len(data) // 2])
        self.fh.flush()
        raise OSError("write failed half-way (injected)")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.fh.close()


@pytest.mark.parametrize("previous", [True, False], ids=["previous-file", "no-file"])
def test_atomic_write__failure_half_way_through_the_write_leaves_no_truncated_file(tmp_path, monkeypatch, previous):
    real_fdopen = os.fdopen
    if previous:
        report.write_table(str(tmp_path), "table1", ROWS[:3], "T", {})
        before = {n: (tmp_path / n).read_text() for n in ("table1.csv", "table1.md")}
    monkeypatch.setattr(os, "fdopen", lambda fd, mode: _HalfWriter(real_fdopen(fd, mode)))
    with pytest.raises(OSError, match="half-way"):
        report.write_table(str(tmp_path), "table1", ROWS, "T", {})
    with pytest.raises(OSError, match="half-way"):
        report.write_json(str(tmp_path / "results.json"), {"rows": ROWS})
    assert _temporaries(tmp_path) == []
    assert not (tmp_path / "results.json").exists()
    if previous:
        assert {n: (tmp_path / n).read_text() for n in ("table1.csv", "table1.md")} == before
    else:
        assert not (tmp_path / "table1.csv").exists() and not (tmp_path / "table1.md").exists()


WRITER = """
import sys
from jaxal import report
out, rows = sys.argv[1], [dict(method="m", condition=f"c{i}", metric="x", mean=i, sd=0.5, n=3) for i in range(20000)]
i = 0
while True:
    report.write_json(out + "/results.json", {"version": i % 2, "rows": rows})
    report.write_table(out, "table1", rows[: 10000 + (i % 2)], "T", {})
    i += 1
    if i == 2:
        print("ready", flush=True)
"""


def test_atomic_write__killed_writer_leaves_complete_files_only(tmp_path):
    """SIGKILL at random moments while results.json and table1.csv are rewritten in a loop: whatever is left under
    a real name parses completely (a killed process may leave a hidden .tmp- file, never a truncated real one)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    for delay in (0.05, 0.13, 0.31, 0.47):
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path)], cwd=REPO, env=env,
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(delay)
        proc.kill()
        proc.wait(timeout=30)
        proc.stdout.close()
        res = json.loads((tmp_path / "results.json").read_text())
        assert res["version"] in (0, 1) and len(res["rows"]) == 20000
        lines = (tmp_path / "table1.csv").read_text().splitlines()
        assert lines[0] == ",".join(report.CSV_HEADER) and len(lines) - 1 in (10000, 10001)
        assert lines[-1].count(",") == 5


def _start(module_args):
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAXAL_CACHE_DIR="off")  # a cold compile: the run cannot finish first
    cmd = [sys.executable, "-m", *module_args]
    # A shell without job control starts background jobs with SIGINT ignored, and children inherit that; a user's
    # Ctrl-C reaches a process with the default disposition, so the child gets it back whatever started pytest.
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _interrupt_when(proc, ready) -> None:
    """Read stdout until ``ready(line)``, send SIGINT, and check the exit: code 130 within seconds, one short line,
    no traceback."""
    try:
        for line in proc.stdout:
            if ready(line):
                break
        else:
            raise AssertionError(proc.stderr.read())
        t0 = time.perf_counter()
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=30)
        elapsed = time.perf_counter() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, (proc.returncode, stderr[-2000:])
    assert elapsed < 5.0, elapsed
    assert "Traceback" not in stderr
    assert [ln for ln in stderr.splitlines() if ln.strip()] == ["jaxal: interrupted"], stderr


@pytest.mark.parametrize("stage", ["building", "compiling"])
def test_cli__ctrl_c_exits_promptly_with_code_130(tmp_path, stage):
    """SIGINT after the first stage line (the build) or after the second (inside the batch's XLA compile, where
    Python alone would wait for the compile and then crash at shutdown): exit 130 within seconds, one short line,
    no traceback, no results."""
    run_dir = tmp_path / "run"
    proc = _start(["jaxal", *TINY_GRID, f"hydra.run.dir={run_dir}"])
    lines = []

    def ready(line):
        assert line.startswith("[jaxal] "), line
        lines.append(line)
        return len(lines) == (1 if stage == "building" else 2)

    _interrupt_when(proc, ready)
    assert not (run_dir / "results.json").exists()


def test_reproduce__ctrl_c_exits_promptly_with_code_130(tmp_path):
    """SIGINT while the first part compiles, with the next part's compile pending in the background: exit 130
    within seconds (no wait for that compile), one short line, no traceback."""
    proc = _start(["jaxal.reproduce", "--quick", "--only", "grid,table3", "--out", str(tmp_path)])
    # the grid's stage line before its compile
    _interrupt_when(proc, lambda line: "compiling and running the batch" in line)
