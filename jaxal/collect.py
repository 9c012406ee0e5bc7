"""``python -m jaxal.collect <multirun dir>``: gather every job's ``table*.csv`` into one long CSV, and every job's
``per_repetition.csv`` into one tidy table.

A Hydra multirun (``python -m jaxal -m +sweep=seeds``) writes one run directory per job, each with its own
``table*.csv`` in the long format ``method, condition, metric, mean, sd, n`` (a sweep's tables add their swept
variables after ``n``) and its ``per_repetition.csv``. This stacks them, adding the job's folder, the table's name
and one column per overridden key of the job (read from ``.hydra/overrides.yaml``, e.g. ``experiment.seed``), so
the sweep can be loaded as one table: ``collected.csv`` (the tables) and ``collected_per_repetition.csv`` (one row
per job, condition, method, n_paired, repetition and metric). Only the standard library and PyYAML (a Hydra
dependency) are used: no JAX import.
"""

from __future__ import annotations

import argparse
import csv
import io
import logging
import os
import sys

import yaml

from jaxal.io import atomic_write
from jaxal.report import CSV_HEADER, PER_REPETITION_HEADER, PER_REPETITION_NAME

DEFAULT_NAME = "collected.csv"
PER_REPETITION_SUFFIX = "_per_repetition"  # collected.csv -> collected_per_repetition.csv
log = logging.getLogger("jaxal.collect")  # not __name__: "__main__" under python -m


def job_dirs(root: str) -> list[str]:
    """Folders under ``root`` (itself included) that hold at least one ``table*.csv``, in natural order."""
    found = []
    for folder, subdirs, files in os.walk(root):
        subdirs[:] = sorted(d for d in subdirs if not d.startswith("."))
        if any(_is_table(f) for f in files):
            found.append(folder)
    return sorted(found, key=_natural_key)


def _is_table(name: str) -> bool:
    return name.startswith("table") and name.endswith(".csv")


def _natural_key(path: str) -> list:
    return [int(p) if p.isdigit() else p for p in path.replace(os.sep, "/").split("/")]


def job_overrides(folder: str) -> dict[str, str]:
    """``key -> value`` of the job's command-line and sweep overrides (``+``/``++``/``~`` prefixes dropped)."""
    path = os.path.join(folder, ".hydra", "overrides.yaml")
    if not os.path.exists(path):
        return {}
    with open(path) as fh:
        items = yaml.safe_load(fh) or []
    out = {}
    for item in items:
        key, _, value = str(item).partition("=")
        key = key.lstrip("+~")
        if not key.startswith("hydra."):
            out[key] = value
    return out


def _stack(root: str, jobs: list[str], tables: dict[str, list[str]], fixed: tuple[str, ...],
           with_table: bool) -> tuple[list[str], list[list[str]]]:
    """(header, rows): every job's CSVs ``tables[job]`` whose header starts with ``fixed``, with the job's folder
    and overrides (and the table's name) in front and the union of their further columns after ``fixed``."""
    overrides = {job: job_overrides(job) for job in jobs}
    keys = list(dict.fromkeys(k for job in jobs for k in overrides[job]))
    read = []
    for job in jobs:
        for name in tables[job]:
            with open(os.path.join(job, name), newline="") as fh:
                reader = csv.DictReader(fh)
                fields = tuple(reader.fieldnames or ())
                if fields[: len(fixed)] != fixed:
                    continue  # not one of jaxal's long-format tables
                read.append((job, name, fields[len(fixed):], list(reader)))
    extra = list(dict.fromkeys(c for *_, more, _ in read for c in more))
    header = ["job", *keys, *(["table"] if with_table else []), *fixed, *extra]
    rows = []
    for job, name, _, records in read:
        front = [os.path.relpath(job, root), *(overrides[job].get(k, "") for k in keys)]
        front += [name[:-4]] if with_table else []
        rows += [[*front, *(r[c] for c in fixed), *(r.get(c, "") for c in extra)] for r in records]
    return header, rows


def collect(root: str) -> tuple[list[str], list[list[str]]]:
    """(header, rows) of every job's tables under ``root``."""
    jobs = job_dirs(root)
    tables = {job: sorted(f for f in os.listdir(job) if _is_table(f)) for job in jobs}
    return _stack(root, jobs, tables, CSV_HEADER, with_table=True)


def collect_per_repetition(root: str) -> tuple[list[str], list[list[str]]]:
    """(header, rows) of every job's ``per_repetition.csv`` under ``root`` (jobs without one are skipped)."""
    jobs = job_dirs(root)
    files = {job: [PER_REPETITION_NAME] if os.path.isfile(os.path.join(job, PER_REPETITION_NAME)) else []
             for job in jobs}
    return _stack(root, jobs, files, PER_REPETITION_HEADER, with_table=False)


def _write_csv(path: str, header: list[str], rows: list[list[str]]) -> None:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    atomic_write(path, buf.getvalue())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m jaxal.collect", description=__doc__.splitlines()[0])
    parser.add_argument("root", help="a multirun directory (hydra.sweep.dir), or any folder of run directories")
    parser.add_argument("-o", "--output", help=f"output CSV (default: <root>/{DEFAULT_NAME}); the per-repetition "
                        f"table goes beside it, its name ending in {PER_REPETITION_SUFFIX}.csv")
    args = parser.parse_args(argv)
    if not os.path.isdir(args.root):
        print(f"jaxal.collect: error: {args.root!r} is not a directory", file=sys.stderr)
        return 2
    header, rows = collect(args.root)
    if not rows:
        print(f"jaxal.collect: error: no table*.csv under {args.root!r}", file=sys.stderr)
        return 1
    out = args.output or os.path.join(args.root, DEFAULT_NAME)
    _write_csv(out, header, rows)
    n_jobs = len({r[0] for r in rows})
    from jaxal import logs

    logs.setup()
    log.info(f"{len(rows)} rows from {n_jobs} job(s) -> {out}")
    rep_header, rep_rows = collect_per_repetition(args.root)
    if rep_rows:
        stem, ext = os.path.splitext(out)
        rep_out = f"{stem}{PER_REPETITION_SUFFIX}{ext or '.csv'}"
        _write_csv(rep_out, rep_header, rep_rows)
        log.info(f"{len(rep_rows)} per-repetition rows from {len({r[0] for r in rep_rows})} job(s) -> {rep_out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
