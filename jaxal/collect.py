"""``python -m jaxal.collect <multirun dir>``: gather every job's ``table*.csv`` into one long CSV.

A Hydra multirun (``python -m jaxal -m +sweep=seeds``) writes one run directory per job, each with its own
``table*.csv`` in the long format ``method, condition, metric, mean, sd, n``. This stacks them, adding the job's
folder, the table's name and one column per overridden key of the job (read from ``.hydra/overrides.yaml``, e.g.
``experiment.seed``), so the sweep can be loaded as one table. Only the standard library and PyYAML (a Hydra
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
from jaxal.report import CSV_HEADER

DEFAULT_NAME = "collected.csv"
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


def collect(root: str) -> tuple[list[str], list[list[str]]]:
    """(header, rows) of every job's tables under ``root``."""
    jobs = job_dirs(root)
    overrides = {job: job_overrides(job) for job in jobs}
    keys = list(dict.fromkeys(k for job in jobs for k in overrides[job]))
    header = ["job", *keys, "table", *CSV_HEADER]
    rows = []
    for job in jobs:
        rel = os.path.relpath(job, root)
        for name in sorted(f for f in os.listdir(job) if _is_table(f)):
            with open(os.path.join(job, name), newline="") as fh:
                reader = csv.DictReader(fh)
                if tuple(reader.fieldnames or ()) != CSV_HEADER:
                    continue  # not one of jaxal's long-format tables
                for r in reader:
                    rows.append([rel, *(overrides[job].get(k, "") for k in keys), name[:-4],
                                 *(r[c] for c in CSV_HEADER)])
    return header, rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m jaxal.collect", description=__doc__.splitlines()[0])
    parser.add_argument("root", help="a multirun directory (hydra.sweep.dir), or any folder of run directories")
    parser.add_argument("-o", "--output", help=f"output CSV (default: <root>/{DEFAULT_NAME})")
    args = parser.parse_args(argv)
    if not os.path.isdir(args.root):
        print(f"jaxal.collect: error: {args.root!r} is not a directory", file=sys.stderr)
        return 2
    header, rows = collect(args.root)
    if not rows:
        print(f"jaxal.collect: error: no table*.csv under {args.root!r}", file=sys.stderr)
        return 1
    out = args.output or os.path.join(args.root, DEFAULT_NAME)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    atomic_write(out, buf.getvalue())
    n_jobs = len({r[0] for r in rows})
    from jaxal import logs

    logs.setup()
    log.info(f"{len(rows)} rows from {n_jobs} job(s) -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
