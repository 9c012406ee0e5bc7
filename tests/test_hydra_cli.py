"""Hydra's command line, whole: sweep functions, ``--cfg job --resolve``, ``--info``, ``--help``, shell completion
through the ``jaxal`` console script; a multirun runs past a bad job, records it in the job's ``error.txt`` and ends
with one line naming the failed jobs; progress goes through logging into jaxal.log."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import yaml
from omegaconf import OmegaConf

from jaxal import cli, config, registry
from tests.conftest import REPO, STATUS_PROBE, TINY_GRID

DOMAINS = registry.names()  # the built-in domains, sorted (configs/domain/ has each one's YAML)

# Keys every built-in domain has: a sweep over domains takes only these.
SMALL_COMMON = ["experiment.n_reps=2", "experiment.figures=false", "experiment.methods=[Proposed,Random]",
                "reirl.n_iters=50", "reirl.n_samples=100", "vi.n_sweeps=200", "lscde.n_kernels=20",
                "lscde.sigma_grid=[0.3,1.0,3.0]", "lscde.lambda_grid=[0.01,0.1,1.0]"]
N_REPS_LINE = "invalid config: experiment.n_reps=0: an integer >= 1"


def _jaxal(args: list[str], exe: list[str] | None = None, env: dict | None = None, timeout: float = 300):
    env = dict(os.environ, JAX_PLATFORMS="cpu", HYDRA_FULL_ERROR="0", **(env or {}))
    cmd = [*(exe or [sys.executable, "-m", "jaxal"]), *args]
    return subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)


def _stderr_lines(proc) -> list[str]:
    return [ln for ln in proc.stderr.splitlines() if ln.strip()]


def _error(job_dir) -> str:
    return (job_dir / cli.ERROR_FILE).read_text().splitlines()[0]


def test_multirun__every_bad_job_is_recorded_and_named(tmp_path):
    """A range() sweep whose two jobs are both bad: both run (job #1 is not lost to job #0), each folder holds its
    error line, and the multirun exits non-zero with one line naming both (number and overrides)."""
    proc = _jaxal(["-m", "experiment.seed=range(0,2)", "experiment.n_reps=0", f"hydra.sweep.dir={tmp_path}"])
    assert proc.returncode == cli.EXIT_JOBS_FAILED, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr + proc.stdout
    assert _stderr_lines(proc) == [
        "jaxal: error: 2 job(s) of the multirun failed (each one's error.txt says why): "
        f"#0 (experiment.seed=0 experiment.n_reps=0): {N_REPS_LINE}; #1 (experiment.seed=1 experiment.n_reps=0): "
        f"{N_REPS_LINE}"]
    for job in ("0", "1"):
        assert _error(tmp_path / job) == N_REPS_LINE
        assert f"[jaxal] job #{job} failed: {N_REPS_LINE}" in proc.stdout
        assert N_REPS_LINE in (tmp_path / job / "jaxal.log").read_text()


def test_multirun__a_failed_job_is_failed_for_hydra_and_later_batches_still_run(tmp_path):
    """Each bad job's JobReturn is FAILED (Hydra's record, read by a callback where the job ran), and with one job
    per batch (Hydra's own basic sweeper would stop after the first) every batch runs and one line names them."""
    proc = _jaxal(["-m", "experiment.seed=range(0,3)", "experiment.n_reps=0", "hydra.sweeper.max_batch_size=1",
                   STATUS_PROBE, f"hydra.sweep.dir={tmp_path}"])
    assert proc.returncode == cli.EXIT_JOBS_FAILED, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr + proc.stdout
    (line,) = _stderr_lines(proc)
    assert line.startswith("jaxal: error: 3 job(s) of the multirun failed") and "#2 (experiment.seed=2" in line, line
    for job in ("0", "1", "2"):
        assert (tmp_path / job / "job_status.txt").read_text() == "FAILED\n", job
        assert _error(tmp_path / job) == N_REPS_LINE


def test_multirun__jaxals_sweeper_is_the_default():
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=cli.CONFIG_DIR, version_base="1.3"):
        cfg = compose("config", overrides=["+sweep=seeds"], return_hydra_config=True)
    assert cfg.hydra.sweeper._target_ == "hydra_plugins.jaxal_sweeper.jaxal_sweeper.JaxalSweeper"
    assert list(cfg.hydra.sweeper.params) == ["experiment.seed"] and cfg.hydra.sweeper.max_batch_size is None


def test_multirun__a_bad_job_does_not_stop_the_good_one(tmp_path):
    """n_paired=3 cannot take 4 folds (job #0 fails inside the job); n_paired=4 runs and writes its results."""
    args = [a for a in TINY_GRID if not a.startswith("domain.n_paired")]
    proc = _jaxal(["-m", "domain.n_paired=3,4", "lscde.n_folds=4", *args, STATUS_PROBE, f"hydra.sweep.dir={tmp_path}"])
    assert proc.returncode == cli.EXIT_JOBS_FAILED, proc.stderr[-3000:]
    lines = _stderr_lines(proc)
    assert len(lines) == 1 and lines[0].startswith("jaxal: error: 1 job(s) of the multirun failed"), lines
    assert "#0 (domain.n_paired=3 lscde.n_folds=4 " in lines[0] and "#1" not in lines[0]
    assert lines[0].endswith("invalid config: lscde.n_folds=4: at most the number of paired samples (3)")
    assert _error(tmp_path / "0").startswith("invalid config: lscde.n_folds=4")
    assert not (tmp_path / "0" / "results.json").exists() and not (tmp_path / "1" / cli.ERROR_FILE).exists()
    assert [(tmp_path / j / "job_status.txt").read_text() for j in ("0", "1")] == ["FAILED\n", "COMPLETED\n"]
    res = json.loads((tmp_path / "1" / "results.json").read_text())
    assert res["settings"]["domain"]["n_paired"] == 4 and res["batch_shape"] == [2, 6, 1, 2]
    # One line per finished job (overrides, headline, time, folder) instead of its tables, then the sweep's folder
    # and the collect command; the tables are in the job's folder.
    assert "Table I" not in proc.stdout and (tmp_path / "1" / "table1.md").exists()
    (job,) = [ln for ln in proc.stdout.splitlines() if ln.startswith("job #")]
    loss = np.mean(res["per_repetition"]["(3,3,3)"]["Proposed"]["policy_loss_1e-2"])
    assert job.startswith("job #1 (domain.n_paired=4 lscde.n_folds=4 ") and f"policy_loss_1e-2 {loss:.2f} / " in job
    assert job.endswith(f" s; {tmp_path / '1'}"), job
    assert proc.stdout.splitlines()[-1] == (f"jaxal: multirun written to {tmp_path}; its tables in one file: "
                                            f"python -m jaxal.collect {tmp_path}")


def test_multirun__choice_over_domains_runs_each(tmp_path):
    proc = _jaxal(["-m", "domain=choice(grid3d2d,linkarms)", *SMALL_COMMON, f"hydra.sweep.dir={tmp_path}"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    domains = [json.loads((tmp_path / job / "results.json").read_text())["domain"] for job in ("0", "1")]
    assert domains == ["grid3d2d", "linkarms"]
    assert not list(tmp_path.rglob(cli.ERROR_FILE))


def test_multirun__glob_over_domains_lists_every_domain(tmp_path):
    """glob(*) expands to every domain (Hydra's own expansion; no job gets past validation here, so no JAX)."""
    proc = _jaxal(["-m", "domain=glob(*)", "experiment.n_reps=0", f"hydra.sweep.dir={tmp_path}"])
    assert proc.returncode == cli.EXIT_JOBS_FAILED, proc.stderr[-3000:]
    (line,) = _stderr_lines(proc)
    assert line.startswith(f"jaxal: error: {len(DOMAINS)} job(s) of the multirun failed"), line
    for i, name in enumerate(DOMAINS):
        assert f"#{i} (domain={name} experiment.n_reps=0): {N_REPS_LINE}" in line, line


@pytest.mark.parametrize("args, line", [
    (["domain=choice(grid3d2d,gridworld)"],
     f"jaxal: error: domain='gridworld': allowed: {', '.join(DOMAINS)}"),
    (["domain=grid3d2d,linkarms", "domain.goals=[[3,3,3]]"],
     "jaxal: error: invalid config: domain.goals='[[3,3,3]]': not a key of domain; allowed: name, expert_goals, "),
    (["experiment.seed=interval(0,1)"], "jaxal: error: 'experiment.seed=interval(0,1)': an interval is sampled"),
    (["+sweep=[seeds,nope]"], "jaxal: error: +sweep='nope': allowed: horizon, seeds"),
])
def test_multirun__an_unknown_option_or_key_stops_before_any_job(tmp_path, args, line):
    proc = _jaxal(["-m", *args, f"hydra.sweep.dir={tmp_path}"], timeout=120)
    assert proc.returncode == cli.EXIT_BAD_CONFIG, proc.stderr[-3000:]
    lines = _stderr_lines(proc)
    assert len(lines) == 1 and lines[0].startswith(line), lines
    assert not tmp_path.exists() or not any(tmp_path.iterdir())


def test_cli__cfg_job_resolve_prints_the_resolved_grids():
    proc = _jaxal(["--cfg", "job", "--resolve", "lscde.n_kernels=7"], timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    cfg = yaml.safe_load(proc.stdout)
    assert cfg["lscde"]["sigma_grid"] == pytest.approx(config.logspace(-1.5, 1.5, 9))
    assert cfg["lscde"]["per_dim_scale_range"] == pytest.approx(list(config.LSCDEConfig().per_dim_scale_range))
    assert cfg["lscde"]["n_kernels"] == 7 and cfg["domain"]["name"] == "grid3d2d"


def test_cli__help_and_info():
    helped = _jaxal(["--help"], timeout=120)
    assert helped.returncode == 0, helped.stderr[-3000:]
    assert f"domain: {', '.join(DOMAINS)}" in helped.stdout and "sweep: horizon, seeds" in helped.stdout
    info = _jaxal(["--info", "defaults", "domain=linkarms"], timeout=120)
    assert info.returncode == 0, info.stderr[-3000:]
    assert "domain/linkarms" in info.stdout


def _console_script() -> str:
    exe = shutil.which("jaxal", path=os.path.dirname(sys.executable))
    if exe is None:
        pytest.skip("the jaxal console script is not installed (pip install -e .)")
    return exe


def test_cli__bash_completion_through_the_console_script():
    exe = [_console_script()]
    env = {"PYTHONPATH": REPO}  # this checkout's jaxal, whichever one the script was installed from
    install = _jaxal(["-sc", "install=bash"], exe=exe, env=env, timeout=120)
    assert install.returncode == 0, install.stderr[-3000:]
    assert install.stdout.rstrip().endswith("complete -o nospace -o default -F hydra_bash_completion jaxal")
    query = _jaxal(["-sc", "query=bash"], exe=exe, env={**env, "COMP_LINE": "jaxal domain="}, timeout=120)
    assert query.returncode == 0, query.stderr[-3000:]
    assert query.stdout.split() == [f"domain={name}" for name in DOMAINS]


# ---------------------------------------------------------------------------------------------------------
# In-process: what a failed job leaves, and which failures the multirun reports


def test_register_sweeper__a_multirun_without_it_is_one_line(monkeypatch, capsys):
    from hydra.core.plugins import Plugins

    cli.register_sweeper(True, [])
    name = "hydra_plugins.jaxal_sweeper.jaxal_sweeper.JaxalSweeper"
    assert Plugins.instance().class_name_to_class[name].__name__ == "JaxalSweeper"
    monkeypatch.setitem(sys.modules, "hydra_plugins.jaxal_sweeper.jaxal_sweeper", None)  # as if not installed
    cli.register_sweeper(False, [])  # a single run does not need it
    cli.register_sweeper(True, ["hydra/sweeper=basic"])  # nor a multirun with another sweeper
    with pytest.raises(SystemExit) as exit_:
        cli.register_sweeper(True, ["experiment.seed=0,1"])
    assert exit_.value.code == cli.EXIT_BAD_CONFIG
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("jaxal: error: jaxal's multirun sweeper cannot be imported") and "reinstall" in line


def test_record_failure__a_crash_keeps_its_traceback(tmp_path):
    try:
        raise RuntimeError("boom\nsecond line")
    except RuntimeError as err:
        assert cli.record_failure(str(tmp_path), 3, err) == "RuntimeError: boom"
    text = (tmp_path / cli.ERROR_FILE).read_text()
    assert text.startswith("RuntimeError: boom\nTraceback (most recent call last):") and "second line" in text
    line = cli.record_failure(str(tmp_path), 3, config.ConfigError("reirl.gamma", 2.0, "a discount rate in [0, 1)"))
    assert (tmp_path / cli.ERROR_FILE).read_text() == line + "\n" == "invalid config: reirl.gamma=2.0: a discount " \
                                                                      "rate in [0, 1)\n"


def _job(sweep, num: int, overrides: list[str], error: str | None):
    job = sweep / str(num)
    (job / ".hydra").mkdir(parents=True)
    OmegaConf.save({"hydra": {"job": {"num": num}, "overrides": {"task": overrides}}}, job / ".hydra" / "hydra.yaml")
    if error is not None:
        (job / cli.ERROR_FILE).write_text(error + "\n")


def test_failed_jobs__only_this_multiruns_failures_in_job_order(tmp_path):
    """An error.txt left by an earlier multirun in the same folder is not reported; new ones are, by job number."""
    hydra_cfg = OmegaConf.create({"hydra": {"sweep": {"dir": str(tmp_path)}}})
    _job(tmp_path, 7, ["experiment.seed=7"], "old failure")
    callback = cli.FailedJobs()
    callback.on_multirun_start(hydra_cfg)
    _job(tmp_path, 10, ["experiment.seed=10"], "invalid config: b")
    _job(tmp_path, 2, ["experiment.seed=2", "domain.horizon=3"], "invalid config: a")
    _job(tmp_path, 3, ["experiment.seed=3"], None)
    callback.on_multirun_end(hydra_cfg)
    assert cli.FailedJobs.failed == [(2, "experiment.seed=2 domain.horizon=3", "invalid config: a"),
                                     (10, "experiment.seed=10", "invalid config: b")]
    assert cli.failed_jobs_line(cli.FailedJobs.failed) == (
        "2 job(s) of the multirun failed (each one's error.txt says why): #2 (experiment.seed=2 domain.horizon=3): "
        "invalid config: a; #10 (experiment.seed=10): invalid config: b")
    callback.on_multirun_start(hydra_cfg)
    (tmp_path / "10" / cli.ERROR_FILE).unlink()  # job 10 rerun and passed; job 2 failed again
    (tmp_path / "2" / cli.ERROR_FILE).write_text("invalid config: a again\n")
    os.utime(tmp_path / "2" / cli.ERROR_FILE, ns=(1, 1))  # a different mtime, whatever the clock's resolution
    callback.on_multirun_end(hydra_cfg)
    assert cli.FailedJobs.failed == [(2, "experiment.seed=2 domain.horizon=3", "invalid config: a again")]
    cli.FailedJobs.failed = []  # main() reads it at exit


# ---------------------------------------------------------------------------------------------------------
# Logging


def test_logging__stages_in_jaxal_log_and_no_other_librarys_info_among_the_tables(tmp_path):
    """A run with figures and an empty matplotlib cache (matplotlib then logs 'generated new fontManager' at INFO):
    the stages, and the batch's progress per chunk of repetitions (by default), go to the console as [jaxal] lines
    and to jaxal.log; matplotlib's INFO line goes to neither."""
    run_dir, mpl = tmp_path / "run", tmp_path / "mpl"
    args = [a for a in TINY_GRID if not a.startswith(("experiment.figures", "experiment.n_reps"))]
    proc = _jaxal([*args, "experiment.n_reps=4", f"hydra.run.dir={run_dir}"], env={"MPLCONFIGDIR": str(mpl)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert list(mpl.glob("fontlist-*.json")), "matplotlib built no font cache: the test would prove nothing"
    assert (run_dir / "fig2_reward.png").exists()
    stages = [ln for ln in proc.stdout.splitlines() if ln.startswith("[jaxal] ")]
    assert stages[0] == "[jaxal] domain grid3d2d: building"
    assert stages[-1].startswith(f"[jaxal] wrote results to {run_dir}")
    log = (run_dir / "jaxal.log").read_text().splitlines()
    assert len(log) == len(stages) and all("][jaxal." in ln and "][INFO] - " in ln for ln in log), log
    progress = [ln for ln in stages if ln.startswith("[jaxal] repetitions ")]  # the default: chunks of 2
    assert [ln.split(" done")[0] for ln in progress] == ["[jaxal] repetitions 2/4", "[jaxal] repetitions 4/4"]
    assert progress[-1].endswith("about 0 s left")
    for stage in stages:
        assert any(ln.endswith(stage.removeprefix("[jaxal] ")) for ln in log), (stage, log)
    assert "fontManager" not in proc.stdout + proc.stderr + "\n".join(log)
    assert "Table I" in proc.stdout and "\n| Proposed " in proc.stdout  # the tables still print to stdout


def test_logging__setup_outside_hydra(tmp_path, capsys):
    """reproduce and collect: the same console lines, their own prefix, a log file; other libraries quiet."""
    import logging

    from jaxal import logs

    logs.setup(str(tmp_path / "x.log"))
    try:
        logging.getLogger("jaxal.runner").info("built")
        logging.getLogger("jaxal.reproduce").info("(1/1) grid: ok")
        logging.getLogger("matplotlib.font_manager").info("generated new fontManager")
        assert capsys.readouterr().out.splitlines() == ["[jaxal] built", "[reproduce] (1/1) grid: ok"]
        log = (tmp_path / "x.log").read_text()
        assert "[jaxal.runner][INFO] - built" in log and "fontManager" not in log
    finally:
        logs.setup()  # drops the file handler
