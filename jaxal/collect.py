"""``python -m jaxal.collect <folder>``: every table and every ``per_repetition.csv`` of a multirun's jobs, each kind
stacked into one CSV.

A Hydra multirun (``python -m jaxal -m +sweep=seeds``) writes one run directory per job. Each finished job holds
results.json (written last), one ``<name>.csv`` per table its domain's ``TableSpec``s name (with ``<name>.md``
beside it: ``table1``, ``table3_classic``, a plug-in's ``corridor``, ...) in the long format ``method, condition,
metric, mean, sd, n`` (a sweep's tables add their swept variables after ``n``), and ``per_repetition.csv``. This
stacks them, adding the job's folder, one column per overridden key of the job (read from
``.hydra/overrides.yaml``, e.g. ``experiment.seed``) and, for the tables, the table's name, so the whole sweep
loads as two tables: ``collected.csv`` and ``collected_per_repetition.csv`` (one row per job, condition, method,
n_paired, repetition and metric).

A table is recognised by what the run wrote, not by its name or by importing its domain: a CSV with the Markdown
twin that every table has, or whose header starts with the long format. So a plug-in's tables are collected on a
machine where the plug-in is not installed, and no JAX is imported. Jobs that failed (``error.txt``) or did not
finish (no results.json) are skipped and named with the reason; a file that is there but cannot be read as jaxal
wrote it (a truncated or foreign results.json, a schema version from a newer jaxal, a CSV that lacks columns) stops
the collection with one line naming the file and what is wrong.
"""

from __future__ import annotations

import argparse
import csv
import io
import logging
import os
import sys
from typing import NamedTuple

import yaml

from jaxal.artifacts import RESULTS_NAME, RunFileError, read_results, run_directory
from jaxal.io import atomic_write
from jaxal.report import CSV_HEADER, PER_REPETITION_HEADER, PER_REPETITION_NAME

DEFAULT_NAME = "collected.csv"
PER_REPETITION_SUFFIX = "_per_repetition"  # collected.csv -> collected_per_repetition.csv
ERROR_FILE = "error.txt"  # a failed multirun job's record (jaxal.cli.ERROR_FILE; cli is not imported: Hydra)
EXIT_NOTHING = 1  # no job had anything to collect
EXIT_BAD_FILE = 2  # not a folder, or a file that cannot be read (the one line names it)
log = logging.getLogger("jaxal.collect")  # not __name__: "__main__" under python -m


class Job(NamedTuple):
    """A finished job: its folder, the file names of its tables, and whether it has a per_repetition.csv."""

    folder: str
    tables: tuple[str, ...]
    per_repetition: bool


class Skipped(NamedTuple):
    """A job folder that has nothing to collect, and why."""

    folder: str
    reason: str


def find_jobs(root: str) -> tuple[list[Job], list[Skipped]]:
    """The run directories under ``root`` (itself included; hidden folders such as ``.hydra`` and ``.submitit``
    not), in natural order: finished jobs (results.json, checked by ``read_results``), and the folders skipped
    with their reason: a failed job (``error.txt``, which a job removes when it starts again) or one that did not
    finish (Hydra's ``.hydra/`` but no results.json). ``RunFileError`` for a results.json that cannot be read."""
    jobs, skipped = [], []
    for folder, subdirs, files in os.walk(run_directory(root)):
        started = ".hydra" in subdirs
        subdirs[:] = sorted(d for d in subdirs if not d.startswith("."))
        if ERROR_FILE in files:
            skipped.append(Skipped(folder, f"failed: {_first_line(os.path.join(folder, ERROR_FILE))}"))
        elif RESULTS_NAME in files:
            read_results(folder)
            jobs.append(Job(folder, tuple(table_files(folder, files)), PER_REPETITION_NAME in files))
        elif started:
            skipped.append(Skipped(folder, f"did not finish: no {RESULTS_NAME} (still running, or stopped early)"))
    return sorted(jobs, key=lambda j: _natural_key(j.folder)), sorted(skipped, key=lambda s: _natural_key(s.folder))


def table_files(folder: str, files: list[str]) -> list[str]:
    """The CSV files of ``folder`` that are tables: those with a ``.md`` of the same name (``report.write_table``
    writes the pair for every ``TableSpec``) or whose header starts with the long format, sorted."""
    names = set(files)
    return sorted(f for f in names if f.endswith(".csv") and f != PER_REPETITION_NAME
                  and (f[:-4] + ".md" in names or _header(os.path.join(folder, f))[: len(CSV_HEADER)] == CSV_HEADER))


def _header(path: str) -> tuple[str, ...]:
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            return tuple(next(csv.reader(fh), ()))
    except (OSError, ValueError, csv.Error):  # not one of jaxal's CSVs: read_csv names the problem where it matters
        return ()


def _first_line(path: str) -> str:
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            return fh.readline().strip() or "(error.txt is empty)"
    except OSError as err:
        return f"(error.txt cannot be read: {err.strerror})"


def _natural_key(path: str) -> list[tuple[int, int, str]]:
    """Job 2 before job 10; a number and a name compare too (numbers first)."""
    return [(0, int(p), "") if p.isdigit() else (1, 0, p) for p in path.replace(os.sep, "/").split("/")]


def job_overrides(folder: str) -> dict[str, str]:
    """``key -> value`` of the job's command-line and sweep overrides (``+``/``++``/``~`` prefixes dropped)."""
    path = os.path.join(folder, ".hydra", "overrides.yaml")
    if not os.path.exists(path):
        return {}
    try:
        with open(path, encoding="utf-8") as fh:
            items = yaml.safe_load(fh) or []
    except (OSError, ValueError, yaml.YAMLError) as err:
        raise RunFileError(path, f"not readable YAML, truncated? ({str(err).splitlines()[0]})") from None
    if not isinstance(items, list):
        raise RunFileError(path, "not a list of overrides (Hydra writes one override per line)")
    out = {}
    for item in items:
        key, _, value = str(item).partition("=")
        key = key.lstrip("+~")
        if not key.startswith("hydra."):
            out[key] = value
    return out


def read_csv(path: str, fixed: tuple[str, ...], kind: str) -> tuple[list[str], list[dict[str, str]]]:
    """(header, rows as dicts) of a CSV that must have every column of ``fixed`` (``kind`` names what it is);
    ``RunFileError`` for missing columns, a row of another length than the header (a truncated file), or bytes
    that are not text."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                raise RunFileError(path, f"empty: no header (a {kind} starts with {','.join(fixed)})")
            missing = [c for c in fixed if c not in header]
            if missing:
                raise RunFileError(path, f"no column {', '.join(missing)} (a {kind} has {','.join(fixed)})")
            rows = []
            for row in reader:
                if not row:
                    continue
                if len(row) != len(header):
                    raise RunFileError(path, f"line {reader.line_num} has {len(row)} fields, the header "
                                             f"{len(header)}: truncated?")
                rows.append(dict(zip(header, row, strict=True)))
    except RunFileError:
        raise
    except (OSError, ValueError, csv.Error) as err:  # ValueError: not UTF-8 text
        raise RunFileError(path, f"cannot be read as CSV: {getattr(err, 'strerror', None) or err}") from None
    return header, rows


def _stack(root: str, files: dict[str, list[str]], fixed: tuple[str, ...], kind: str,
           with_table: bool) -> tuple[list[str], list[list[str]]]:
    """(header, rows): every job's CSVs ``files[job]`` (each with the columns ``fixed``), with the job's folder and
    overrides (and the table's name) in front and the union of their further columns after ``fixed``."""
    overrides = {job: job_overrides(job) for job in files}
    keys = list(dict.fromkeys(k for job in files for k in overrides[job]))
    read = []
    for job, names in files.items():
        for name in names:
            header, records = read_csv(os.path.join(job, name), fixed, kind)
            read.append((job, name, [c for c in header if c not in fixed], records))
    extra = list(dict.fromkeys(c for *_, more, _ in read for c in more))
    header = ["job", *keys, *(["table"] if with_table else []), *fixed, *extra]
    rows = []
    for job, name, _, records in read:
        front = [os.path.relpath(job, root), *(overrides[job].get(k, "") for k in keys)]
        front += [name[:-4]] if with_table else []
        rows += [[*front, *(r[c] for c in fixed), *(r.get(c, "") for c in extra)] for r in records]
    return header, rows


class Collected(NamedTuple):
    """What ``gather`` found: the stacked tables and per-repetition rows (each ``(header, rows)``), the finished
    jobs and the skipped folders with their reasons."""

    tables: tuple[list[str], list[list[str]]]
    per_repetition: tuple[list[str], list[list[str]]]
    jobs: list[Job]
    skipped: list[Skipped]


def gather(root: str) -> Collected:
    """Every finished job's tables and per_repetition.csv under ``root`` (``RunFileError`` for a file that cannot
    be read)."""
    jobs, skipped = find_jobs(root)
    tables = _stack(root, {j.folder: list(j.tables) for j in jobs}, CSV_HEADER, "jaxal table", with_table=True)
    per_rep = _stack(root, {j.folder: [PER_REPETITION_NAME] for j in jobs if j.per_repetition},
                     PER_REPETITION_HEADER, PER_REPETITION_NAME, with_table=False)
    return Collected(tables, per_rep, jobs, skipped)


def collect(root: str) -> tuple[list[str], list[list[str]]]:
    """(header, rows) of every finished job's tables under ``root``."""
    return gather(root).tables


def collect_per_repetition(root: str) -> tuple[list[str], list[list[str]]]:
    """(header, rows) of every finished job's ``per_repetition.csv`` under ``root``."""
    return gather(root).per_repetition


def _write_csv(path: str, header: list[str], rows: list[list[str]]) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    atomic_write(path, buf.getvalue())


DESCRIPTION = """\
Gather a multirun's results: every finished job's tables into one long CSV, and every job's per_repetition.csv
into one tidy CSV beside it.

A table is any <name>.csv that a run wrote for one of its domain's tables (it has <name>.md beside it, or its header
starts with method,condition,metric,mean,sd,n), whatever the name (table1, table3_classic, a plug-in's own), so
every domain's tables are collected. Each row gets the job's folder, one column per overridden key of the job (from
.hydra/overrides.yaml, e.g. experiment.seed) and the table's name. Failed jobs (error.txt) and jobs that did not
finish (no results.json) are skipped and listed with the reason. No JAX is imported."""

EPILOG = """\
outputs:
  <root>/collected.csv                  job, <overridden keys>, table, method, condition, metric, mean, sd, n, and a
                                        sweep's own columns (condition_label, n_paired)
  <root>/collected_per_repetition.csv   job, <overridden keys>, condition, method, n_paired, repetition, metric, value

exit status:
  0  something was collected (skipped jobs are listed, not errors)
  1  nothing could be collected (no finished job under the folder)
  2  the folder does not exist, or a file cannot be read as jaxal wrote it (truncated, foreign, from a newer jaxal,
     a CSV lacking columns): one line names the file and what is wrong

examples:
  python -m jaxal.collect multirun/2026-01-01/12-00-00
  python -m jaxal.collect multirun/2026-01-01/12-00-00 -o seeds.csv   # and seeds_per_repetition.csv"""


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m jaxal.collect", description=DESCRIPTION, epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("root", help="a multirun directory (hydra.sweep.dir), or any folder of run directories")
    p.add_argument("-o", "--output", help=f"the tables' CSV (default: <root>/{DEFAULT_NAME}); the per-repetition "
                   f"CSV goes beside it, its name ending in {PER_REPETITION_SUFFIX}.csv")
    return p


def _error(message: str, code: int) -> int:
    print(f"jaxal.collect: error: {message}", file=sys.stderr)
    return code


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        found = gather(args.root)
    except RunFileError as err:
        return _error(str(err), EXIT_BAD_FILE)
    from jaxal import logs

    logs.setup()
    for s in found.skipped:
        log.warning(f"skipped {os.path.relpath(s.folder, args.root)}: {s.reason}")
    (header, rows), (rep_header, rep_rows) = found.tables, found.per_repetition
    if not rows and not rep_rows:
        why = (f"{len(found.skipped)} job(s) skipped (listed above), none finished" if found.skipped
               else f"no run directory (a folder holding {RESULTS_NAME}) with a table or {PER_REPETITION_NAME}")
        return _error(f"nothing to collect under {args.root!r}: {why}", EXIT_NOTHING)
    for job in found.jobs:
        if not job.per_repetition:
            log.warning(f"{os.path.relpath(job.folder, args.root)} has no {PER_REPETITION_NAME}: its tables only")
    out = args.output or os.path.join(args.root, DEFAULT_NAME)
    stem, ext = os.path.splitext(out)
    rep_out = f"{stem}{PER_REPETITION_SUFFIX}{ext or '.csv'}"
    for path, head, body in ((out, header, rows), (rep_out, rep_header, rep_rows)):
        try:
            if body:
                _write_csv(path, head, body)
        except OSError as err:
            return _error(f"{path}: cannot be written: {err.strerror or err}", EXIT_BAD_FILE)
    if rows:
        log.info(f"{len(rows)} rows of tables from {len({r[0] for r in rows})} job(s) -> {out}")
    if rep_rows:
        log.info(f"{len(rep_rows)} per-repetition rows from {len({r[0] for r in rep_rows})} job(s) -> {rep_out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
