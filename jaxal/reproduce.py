"""``make reproduce`` / ``python -m jaxal.reproduce``: every table and figure of the paper in one folder.

Runs, one after another in this process, the four parts of the paper with its settings (the configs' defaults):

  grid         Tables I, II and Fig. 2      python -m jaxal domain=grid3d2d                     (sec. IV-A)
  table3       Table III                    python -m jaxal domain=grid3d2d experiment=table3   (sec. IV-A)
  linkarms     Table IV, Figs. 3 and 4      python -m jaxal domain=linkarms                     (sec. IV-B)
  mc2pendulum  Fig. 5                       python -m jaxal domain=mc2pendulum                  (sec. IV-C)

and, only when named in ``--only`` (beyond the paper, and longer than the four together):

  table3_ot    Table III with unpaired samples coupled by optimal transport (docs/alignment.md)
               python -m jaxal domain=grid3d2d experiment=table3_ot

into ``reproduce/<timestamp>/<part>/`` (each part's usual outputs: results.json, tables as .csv and .md, figures
as .png) and writes ``reproduce/<timestamp>/REPORT.md``, which gathers the tables in the paper's layout, embeds the
figures, and records the settings, the reproduction decisions (links), the versions, the device, the machine's
load and the time of each part. Each part is composed with Hydra's compose API from ``configs/`` exactly as the
command line would, and run by ``jaxal.cli.run``; one process means JAX starts once and the parts share its
compilation cache.

    python -m jaxal.reproduce                      # the paper's settings
    python -m jaxal.reproduce --quick              # tiny sizes: the same code paths in about a minute
    python -m jaxal.reproduce --only grid,table3   # some parts
    python -m jaxal.reproduce --only table3_ot     # the extended Table III (not in the default run)
    python -m jaxal.reproduce experiment.devices=auto   # extra overrides for every part

Exit code 0 when every part ran, 1 when one failed (the report says which and why), 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import logging
import os
import platform
import resource
import sys
import time
import traceback
from typing import NamedTuple

from jaxal import __version__, machine
from jaxal.io import atomic_write
from jaxal.paths import CHECKOUT_DIR, CONFIG_DIR

DEFAULT_OUT = "reproduce"  # under the current directory, never next to the package
BUDGET_S = 15 * 60  # the promise: the whole paper within 15 minutes on a 2-core laptop


class Part(NamedTuple):
    """One part of the paper: a Hydra composition and what it produces."""

    name: str
    title: str
    section: str
    overrides: tuple[str, ...]
    quick: tuple[str, ...]  # extra overrides of --quick (tiny sizes, the same code paths)
    doc: str | None  # the domain's own notes (relative to the repository)
    paper: bool = True  # one of the paper's parts, run by default; False: beyond the paper, run when named


QUICK_GRID = (
    "domain.expert_shape=[5,5,5]", "domain.agent_shape=[5,5]", "domain.n_paired=20", "domain.n_demos=5",
    "domain.horizon=10", "lscde.n_kernels=20", "lscde.sigma_grid=[0.3,1.0,3.0]", "lscde.lambda_grid=[0.01,0.1,1.0]",
    "reirl.n_samples=100", "reirl.n_iters=60", "vi.n_sweeps=200", "experiment.n_reps=2",
)

PARTS = (
    Part("grid", "Tables I and II, Fig. 2: 3D -> 2D grid world", "IV-A", ("domain=grid3d2d",),
         (*QUICK_GRID, "domain.goals=[[3,3,3],[4,4,1],[4,4,4]]"), None),
    Part("table3", "Table III: policy loss vs the number of paired samples", "IV-A",
         ("domain=grid3d2d", "experiment=table3"),
         (*QUICK_GRID, "domain.goals=[[4,4,4]]", "experiment.sweep.n_paired=[6,10,20]"), "docs/sweeps.md"),
    Part("linkarms", "Table IV, Figs. 3 and 4: 2-link expert -> 3-link agent", "IV-B", ("domain=linkarms",),
         ("experiment.n_reps=2", "reirl.n_iters=50", "reirl.n_samples=100", "vi.n_sweeps=400"), "docs/linkarms.md"),
    Part("mc2pendulum", "Fig. 5: mountain car -> pendulum swing-up", "IV-C", ("domain=mc2pendulum",),
         ("domain.n_demos=3", "domain.n_paired=30", "domain.explore_candidates=32", "domain.dpg.n_episodes=12",
          "domain.dpg.chunk=5", "domain.dpg.max_steps=60", "domain.dpg.window=4", "lscde.n_kernels=30",
          "lscde.sigma_grid=[0.3,1.0]", "lscde.lambda_grid=[0.1,1.0]", "reirl.n_samples=40", "reirl.n_iters=10",
          "experiment.n_reps=2"), "docs/mc2pendulum.md"),
    Part("table3_ot", "Beyond the paper: Table III with unpaired samples coupled by optimal transport", "IV-A",
         ("domain=grid3d2d", "experiment=table3_ot"),
         (*QUICK_GRID, "domain.goals=[[4,4,4]]", "experiment.sweep.n_paired=[0,3,6]",
          "experiment.sweep.n_unpaired=[0,40]"), "docs/alignment.md", paper=False),
)
PART_NAMES = tuple(p.name for p in PARTS)
DEFAULT_PARTS = tuple(p.name for p in PARTS if p.paper)  # what a plain ``make reproduce`` runs
# The settings shown in the report for every part (the rest is in each part's results.json).
SHOWN_SECTIONS = ("domain", "experiment", "lscde", "reirl", "mapping", "features", "vi")


log = logging.getLogger("jaxal.reproduce")  # not __name__: "__main__" under python -m


def say(message: str) -> None:
    """A progress line of the reproduction (``[reproduce] message``; also in <out>/reproduce.log)."""
    log.info(message)


def cpu_seconds() -> float:
    """User + system CPU seconds of this process so far (all threads): a load-independent cost."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def git_revision() -> str:
    """The checkout's short commit, marked when tracked files differ from it; "unknown" for an installed package."""
    commit, dirty = machine.git_revision(short=True)
    return f"{commit}{' (with uncommitted changes)' if dirty else ''}" if commit else "unknown"


def versions() -> dict:
    out = {"jaxal": __version__, "python": platform.python_version()}
    for pkg in ("jax", "jaxlib", "optax", "hydra-core", "omegaconf", "numpy", "matplotlib"):
        out[pkg] = machine.dist_version(pkg) or "not installed"
    return out


def compose(part: Part, quick: bool, extra: list[str]):
    """The part's config, composed from configs/ as ``python -m jaxal <overrides>`` would."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    import jaxal.cli  # noqa: F401  (registers sweeps/ in Hydra's ConfigStore, as the CLI does)

    overrides = [*part.overrides, *(part.quick if quick else ()), *extra]
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3", job_name="jaxal"):
        return hydra_compose(config_name="config", overrides=overrides), overrides


def compile_next(part: Part, quick: bool, extra: list[str], ahead) -> None:
    """Start building and compiling ``part``'s batch in the background (``ahead.start``, a
    ``jaxal.engine.ahead.CompileAhead``), so the part finds it compiled when its turn comes. Skipped, for the part
    to do it itself, where its config does not load or runs in float64 (a process-wide switch)."""
    import jax

    from jaxal import cli, config
    from jaxal.engine import devices

    try:
        cfg, _ = compose(part, quick, extra)
        settings = config.load(cfg)
        if settings.experiment.x64:
            return
        module = config.domain_module(settings.domain.name)
        cli.enable_compilation_cache()
        devices.request_cpu_devices(settings)  # the parts share their overrides, so their devices agree
        jax.devices()  # the backends start here, in the main thread, before the background compile
    except Exception:  # noqa: BLE001 - the part meets the same error when it runs, and reports it
        return
    ahead.start(lambda: module.build(settings), settings, config.hypers(settings))


def run_part(part: Part, out_dir: str, quick: bool, extra: list[str], ahead=None) -> dict:
    """Run one part into ``out_dir``, taking its batch from ``ahead`` where it was compiled there; never raises (a
    failure is recorded for the report)."""
    from omegaconf import OmegaConf

    from jaxal import cli

    os.makedirs(out_dir, exist_ok=True)
    record = {"name": part.name, "status": "failed", "wall_s": 0.0, "cpu_s": 0.0, "error": None}
    t0, c0 = time.perf_counter(), cpu_seconds()
    try:
        cfg, overrides = compose(part, quick, extra)
        record["overrides"] = overrides
        atomic_write(os.path.join(out_dir, "config.yaml"), OmegaConf.to_yaml(cfg, resolve=True))
        cli.run(cfg, out_dir, ahead=ahead)
        record["status"] = "ok"
    except SystemExit as err:  # cli.run exits 2 on a bad config, after printing the reason
        record["error"] = f"exited with code {err.code} (see the messages above)"
    except Exception:  # noqa: BLE001  (one part's failure must not lose the others)
        record["error"] = traceback.format_exc(limit=8)
        log.error("%s failed:\n%s", part.name, record["error"])
    record["wall_s"] = time.perf_counter() - t0
    record["cpu_s"] = cpu_seconds() - c0
    return record


# ---------------------------------------------------------------------------------------------------------
# REPORT.md


def _rel(path: str, start: str) -> str:
    return os.path.relpath(path, start).replace(os.sep, "/")


def _results(part_dir: str) -> dict:
    try:
        with open(os.path.join(part_dir, "results.json")) as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return {}


def _fmt_s(x) -> str:
    return "" if x is None else f"{x:.1f}"


def _flatten(prefix: str, value, out: list[str]) -> None:
    if isinstance(value, dict) and value:
        for key, sub in value.items():
            _flatten(f"{prefix}.{key}" if prefix else str(key), sub, out)
    elif isinstance(value, str) and value.replace("_", "").isalnum():
        out.append(f"{prefix}={value}")
    else:
        out.append(f"{prefix}={json.dumps(value, separators=(',', ':'))}")


def _settings_lines(results: dict) -> str:
    """The part's resolved settings as Hydra overrides, one a line (what to paste to change one)."""
    settings = results.get("settings") or {}
    out: list[str] = []
    for section in SHOWN_SECTIONS:
        if section in settings:
            _flatten(section, settings[section], out)
    return "\n".join(out) if out else "(not available)"


def _diagnostics(results: dict) -> list[str]:
    """The part's diagnostics in words (``report.DIAGNOSTICS``), as Markdown list items."""
    from jaxal import report

    summary = results.get("summary") or {}
    items = [report.convergence_text(summary), *report.diagnostics_lines(summary)]
    if "success" in summary:
        items.append("swings up (trials whose final greedy policy swings up from hanging): "
                     + ", ".join(f"{k} {v}" for k, v in summary["success"].items()))
    return [f"- {item}" for item in items]


def _paper_lines(root: str, records: list[dict]) -> list[str]:
    """Per part, the summary line of every table shown beside the paper's (from the tables' CSVs)."""
    from jaxal import paper

    lines = []
    for r in records:
        part_dir = os.path.join(root, r["name"])
        csvs = sorted(f for f in os.listdir(part_dir) if f.endswith(".csv")) if os.path.isdir(part_dir) else []
        for name in csvs:
            try:
                found = paper.summaries_from_csv(os.path.join(part_dir, name))
            except (OSError, ValueError, csv.Error):
                continue
            lines += [f"- [{r['name']}](#{r['name']}) `{name}`: {line}." for line in found]
    return lines


def write_report(root: str, records: list[dict], meta: dict) -> str:
    """Assemble ``root/REPORT.md`` from the parts' folders; returns its path."""
    repo = _rel(CHECKOUT_DIR, root) if CHECKOUT_DIR is not None else None

    def doc(text: str, path: str) -> str:  # a link into the checkout; from an installed package, the source path
        return f"[{text}]({repo}/{path})" if repo is not None else f"`{path}` (in jaxal's source)"

    total = sum(r["wall_s"] for r in records)
    lines = [
        "# jaxal: reproduction of \"Apprenticeship Learning in an Incompatible Feature Space\"",
        "",
        f"Generated by `python -m jaxal.reproduce{' --quick' if meta['quick'] else ''}"
        f"{' ' + ' '.join(meta['extra']) if meta['extra'] else ''}` on {meta['started']} "
        f"(jaxal {meta['versions']['jaxal']}, commit {meta['git']}).",
        "",
    ]
    if meta["quick"]:
        lines += ["> **Quick mode**: tiny sizes that exercise the same code paths. These numbers are NOT the paper's "
                  "settings; run `make reproduce` for those.", ""]
    failed = [r["name"] for r in records if r["status"] != "ok"]
    verdict = f"**{len(failed)} part(s) failed: {', '.join(failed)}.**" if failed else "All parts ran."
    over = total > BUDGET_S
    lines += [
        f"{verdict} Total {total:.0f} s wall ({total / 60:.1f} min; budget {BUDGET_S // 60} min on a 2-core laptop"
        f"{', EXCEEDED' if over else ''}), {sum(r['cpu_s'] for r in records):.0f} s of CPU.",
        "",
        "| part | paper | status | wall s | CPU s | compile s | run s | outputs |",
        "|---|---|---|---|---|---|---|---|",
    ]
    parts = {p.name: p for p in PARTS}
    for r in records:
        res = _results(os.path.join(root, r["name"]))
        timing = res.get("timing") or {}
        lines.append(
            f"| [{r['name']}](#{r['name']}) | {parts[r['name']].title.split(':')[0]} (sec. {parts[r['name']].section}) "
            f"| {r['status']} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {_fmt_s(timing.get('compile_s'))} "
            f"| {_fmt_s(timing.get('run_s'))} | [{r['name']}/]({r['name']}/) |"
        )
    from jaxal import paper

    compared = _paper_lines(root, records)
    lines += ["", "## jaxal beside the paper", ""]
    if compared:
        lines += [f"Each table below shows the paper's rows under jaxal's with a verdict per cell; {paper.RULE}. "
                  "A cell is compared wherever the run's condition is the paper's task; with other sizes than the "
                  "paper's (each part's settings below) the verdicts compare those sizes, not a reproduction.",
                  "", *compared]
    else:
        lines += ["No table of this run has a cell with a paper value: the paper reports its own task's "
                  "conditions only" + (" and quick mode changes them." if meta["quick"] else ".")]
    env = meta["devices"]
    load0, load1 = meta["load_start"], meta["load_end"]
    lines += [
        "",
        "## Machine, device and versions",
        "",
        f"- Device: {env['platform']} ({', '.join(env['devices'])}; {env['device_kind']}), "
        f"{'float64' if env['x64'] else 'float32'}.",
        f"- CPU: {meta['cpu']}, {meta['cores']} usable cores ({os.cpu_count()} logical).",
        "- Load average (1, 5, 15 min): "
        + (f"{load0[0]:.2f}, {load0[1]:.2f}, {load0[2]:.2f} at the start; "
           f"{load1[0]:.2f}, {load1[1]:.2f}, {load1[2]:.2f} at the end" if load0 and load1 else "not available")
        + ". A load above the number of cores means other work shared the machine and inflated the wall times; "
          "the CPU seconds are this process's own.",
        f"- Platform: {platform.platform()}.",
        "- Versions: " + ", ".join(f"{k} {v}" for k, v in meta["versions"].items()) + ".",
        f"- JAX persistent compilation cache: `{meta['cache']}` (a warm cache shortens the compile times). Each "
        "part's batch is compiled in the background while the part before it runs, so a part's compile time is "
        "its wait for that compile, and its CPU seconds include the next part's compile.",
        "",
        "## Settings and reproduction decisions",
        "",
        "Every part runs with the paper's settings, i.e. the defaults of `configs/` (each part's resolved config is "
        "its `config.yaml`; `results.json` holds it too, with per-repetition metrics). Where the paper is silent "
        "jaxal decides, and every decision is recorded, with its reason, in:",
        "",
        f"- {doc('README: Reproduction notes', 'README.md#reproduction-notes')} (all domains)",
        f"- {doc('docs/linkarms.md', 'docs/linkarms.md')}, {doc('docs/mc2pendulum.md', 'docs/mc2pendulum.md')}, "
        f"{doc('docs/sweeps.md', 'docs/sweeps.md')} (Table III)",
        f"- {doc('docs/api.md', 'docs/api.md')} (the Python API, to run Algorithm 1 on another problem)",
        "",
    ]
    for r in records:
        part = parts[r["name"]]
        part_dir = os.path.join(root, part.name)
        res = _results(part_dir)
        lines += [f"<a id=\"{part.name}\"></a>", "", f"## {part.name}: {part.title} (sec. {part.section})", ""]
        lines += [f"Command: `python -m jaxal {' '.join(r.get('overrides') or part.overrides)}` "
                  f"(outputs in [{part.name}/]({part.name}/)). Wall {r['wall_s']:.1f} s, CPU {r['cpu_s']:.1f} s"
                  + (f"; compile {_fmt_s(res['timing'].get('compile_s'))} s, run {_fmt_s(res['timing'].get('run_s'))} s"
                     if res.get("timing") else "") + "."]
        if part.doc:
            lines += ["", f"Decisions specific to this part: {doc(part.doc, part.doc)}."]
        lines.append("")
        if r["status"] != "ok":
            lines += ["**This part failed:**", "", "```", (r["error"] or "").rstrip(), "```", ""]
        tables = sorted(f for f in os.listdir(part_dir) if f.endswith(".md")) if os.path.isdir(part_dir) else []
        for name in tables:
            with open(os.path.join(part_dir, name)) as fh:
                lines += [fh.read().rstrip(), "", f"(`{part.name}/{name}`; long form in "
                          f"[`{name[:-3]}.csv`]({part.name}/{name[:-3]}.csv))", ""]
        figures = sorted(f for f in os.listdir(part_dir) if f.endswith(".png")) if os.path.isdir(part_dir) else []
        for name in figures:
            lines += [f"![{part.name}: {name}]({part.name}/{name})", "", f"`{part.name}/{name}`", ""]
        if res:
            if res.get("batch_shape"):
                lines += [f"Batch shape {res['batch_shape']} ({', '.join(res.get('batch_axes') or [])}). "
                          "Diagnostics, counted over the whole batch (results.json's `summary`):", "",
                          *_diagnostics(res), ""]
            lines += ["<details><summary>Settings of this part (resolved, as overrides)</summary>", "", "```",
                      _settings_lines(res), "```", "", "</details>", ""]
    path = os.path.join(root, "REPORT.md")
    atomic_write(path, "\n".join(lines).rstrip() + "\n")
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m jaxal.reproduce", description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes (a smoke test of every part)")
    more = ",".join(n for n in PART_NAMES if n not in DEFAULT_PARTS)
    parser.add_argument("--only", default=",".join(DEFAULT_PARTS),
                        help=f"comma-separated parts to run, in order (default: the paper's, "
                             f"{','.join(DEFAULT_PARTS)}; also {more})")
    parser.add_argument("--out", default=DEFAULT_OUT, help="parent folder of the timestamped output folder")
    parser.add_argument("overrides", nargs="*", help="extra Hydra overrides for every part, e.g. experiment.seed=1")
    args = parser.parse_args(argv)
    names = [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in names if n not in PART_NAMES]
    if unknown or not names:
        parser.error(f"--only: unknown part(s) {unknown}; allowed: {', '.join(PART_NAMES)}")
    from jaxal.cli import precheck_groups

    precheck_groups(args.overrides)  # an unknown domain=/experiment= exits 2 before any work

    stamp = datetime.datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
    root = os.path.join(os.path.abspath(args.out), stamp + ("_quick" if args.quick else ""))
    os.makedirs(root, exist_ok=True)
    from jaxal import logs

    logs.setup(os.path.join(root, "reproduce.log"))  # every part's stages too, as jaxal.log in a Hydra run
    from jaxal.engine.devices import usable_cores

    meta = {
        "quick": args.quick, "extra": list(args.overrides),
        "started": datetime.datetime.now().isoformat(timespec="seconds"),
        "git": git_revision(), "versions": versions(), "cpu": machine.cpu_model(), "cores": usable_cores(),
        "load_start": machine.load_average(),
        "cache": os.environ.get("JAXAL_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "jaxal", "jax")),
    }
    load = meta["load_start"]
    say(f"{len(names)} part(s) into {root}{' (quick: tiny sizes)' if args.quick else ''}; "
        f"{meta['cores']} cores, load average {load[0]:.2f}" if load else f"{len(names)} part(s) into {root}")
    parts = {p.name: p for p in PARTS}
    records = []
    from jaxal.cli import exit_interrupted, watch_interrupts
    from jaxal.engine.ahead import CompileAhead  # imports JAX, after the arguments are known to be valid

    watch_interrupts()  # Ctrl-C ends the run within a second, also inside an XLA compile

    t_all = time.perf_counter()
    ahead = CompileAhead()  # the next part's batch, compiled while this part runs
    try:
        for i, name in enumerate(names, 1):
            part = parts[name]
            say(f"({i}/{len(names)}) {name}: {part.title} (sec. {part.section}) ...")
            if i < len(names):  # the next part compiles while this one runs (docs/design.md 5)
                compile_next(parts[names[i]], args.quick, list(args.overrides), ahead)
            rec = run_part(part, os.path.join(root, name), args.quick, list(args.overrides), ahead)
            ahead.release()  # the part may have stopped before its compile: the next must not wait
            records.append(rec)
            elapsed = time.perf_counter() - t_all
            say(f"({i}/{len(names)}) {name}: {rec['status']} in {rec['wall_s']:.1f} s (CPU {rec['cpu_s']:.1f} s); "
                f"{elapsed:.0f} s so far")
            meta["devices"] = machine.devices()  # JAX is initialised by now
            meta["load_end"] = machine.load_average()
            write_report(root, records, meta)  # after every part, so an interrupted run still has a report
    except KeyboardInterrupt:
        exit_interrupted()  # at once, as the CLI does: not after a compile running in the background
    finally:
        ahead.finish()  # a compile no part took (its run failed first)
    report = write_report(root, records, meta)
    failed = [r["name"] for r in records if r["status"] != "ok"]
    total = time.perf_counter() - t_all
    say(f"{'FAILED: ' + ', '.join(failed) if failed else 'all parts ran'}; total {total:.0f} s "
        f"({total / 60:.1f} min); report: {report}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
