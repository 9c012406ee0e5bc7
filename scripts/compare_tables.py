"""Compare the CSV tables of two ``make reproduce`` outputs: byte for byte, and cell by cell where they differ.

``python -m jaxal.reproduce`` writes ``<out>/<timestamp>/<part>/*.csv``. A refactor must leave every table
bit-identical at the same seeds; this says whether it did:

    python scripts/compare_tables.py BEFORE AFTER
    python scripts/compare_tables.py reproduce-before/2026-01-01_10-00-00 reproduce/2026-01-02_09-30-00

BEFORE and AFTER are each one run's folder (``<out>/<timestamp>``, holding ``<part>/*.csv``) or an ``--out``
folder of ``make reproduce`` (``<out>``, holding timestamps), of which the newest run with tables is taken. Every
CSV of either side is listed: identical, differing (each differing cell by row, its key cells and the column, with
both values; a changed header or row count too), or missing on one side (a whole part missing is named once).
Only the CSV tables are compared: results.json holds timings and the figures hold rendering details.

Exit code 0 when every table is byte-identical and both sides hold the same tables, 1 on any difference, 2 for bad
arguments (a folder that does not exist or holds no CSV table). Standard library only (no JAX start-up).
"""

from __future__ import annotations

import argparse
import csv
import io
import os
import sys
from collections.abc import Iterator


class BadArgument(Exception):
    """A folder that is not a reproduce output (exit code 2)."""


def _csvs(folder: str) -> list[str]:
    """Every ``*.csv`` under ``folder``, as sorted relative paths with ``/`` separators."""
    found = []
    for d, dirs, files in os.walk(folder):
        dirs.sort()
        found += [os.path.relpath(os.path.join(d, f), folder).replace(os.sep, "/") for f in files if f.endswith(".csv")]
    return sorted(found)


def _has_part_tables(folder: str) -> bool:
    # One run's folder: <part>/*.csv one level down.
    return any(os.path.isfile(os.path.join(folder, part, f))
               for part in os.listdir(folder) if os.path.isdir(os.path.join(folder, part))
               for f in os.listdir(os.path.join(folder, part)) if f.endswith(".csv"))


def resolve_run(path: str) -> str:
    """The run folder (``<out>/<timestamp>``) that ``path`` names: itself, or the newest run inside it."""
    if not os.path.isdir(path):
        raise BadArgument(f"{path}: not a folder")
    if _has_part_tables(path):
        return path
    # An --out folder: its timestamps (Y-m-d_H-M-S) sort in time order as names.
    runs = sorted(d for d in os.listdir(path) if os.path.isdir(os.path.join(path, d))
                  and _has_part_tables(os.path.join(path, d)))
    if not runs:
        raise BadArgument(f"{path}: no CSV table in <part>/*.csv or <timestamp>/<part>/*.csv (not a reproduce output)")
    return os.path.join(path, runs[-1])


def _read(path: str) -> list[list[str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.reader(io.StringIO(fh.read())))


def _key(header: list[str], row: list[str], upto: int) -> str:
    """The row's cells left of column ``upto`` (the long tables' keys: method, condition, metric)."""
    return ", ".join(f"{h}={v}" for h, v in zip(header[:upto], row[:upto], strict=False))


def diff_cells(before: list[list[str]], after: list[list[str]]) -> Iterator[str]:
    """One line per difference between two parsed CSV tables (header first, then rows by position)."""
    h0, h1 = (before[0] if before else []), (after[0] if after else [])
    if h0 != h1:
        yield f"header: {h0} -> {h1}"
    cols = [c for c in h0 if c in h1]  # cells are compared by column name where the headers differ
    i0, i1 = {c: h0.index(c) for c in cols}, {c: h1.index(c) for c in cols}
    rows0, rows1 = before[1:], after[1:]
    if len(rows0) != len(rows1):
        yield f"rows: {len(rows0)} -> {len(rows1)}"
    for n, (r0, r1) in enumerate(zip(rows0, rows1, strict=False), start=2):  # n: the line in the file
        for c in cols:
            v0 = r0[i0[c]] if i0[c] < len(r0) else "<absent>"
            v1 = r1[i1[c]] if i1[c] < len(r1) else "<absent>"
            if v0 != v1:
                key = _key(h0, r0, i0[c])
                yield f"line {n}{f' ({key})' if key else ''}, column {c}: {v0} -> {v1}"
    for n, r in enumerate(rows0[len(rows1):], start=2 + len(rows1)):
        yield f"line {n} only before: {','.join(r)}"
    for n, r in enumerate(rows1[len(rows0):], start=2 + len(rows0)):
        yield f"line {n} only after: {','.join(r)}"


def compare(before: str, after: str, out=sys.stdout, max_cells: int = 50) -> int:
    """Compare two run folders; print the listing to ``out``; return 0 (all identical) or 1 (any difference)."""
    t0, t1 = _csvs(before), _csvs(after)
    s0, s1 = set(t0), set(t1)
    parts0, parts1 = {t.split("/")[0] for t in t0}, {t.split("/")[0] for t in t1}
    print(f"before: {before}\nafter:  {after}", file=out)
    counts = {"identical": 0, "differ": 0, "missing": 0}
    for part in sorted(parts0 ^ parts1):
        side = "after" if part in parts0 else "before"
        print(f"{part}/: part missing in {side}", file=out)
    for table in sorted(s0 | s1):
        part = table.split("/")[0]
        if table not in s0 or table not in s1:
            counts["missing"] += 1
            if part in parts0 and part in parts1:  # a whole missing part is named once above
                print(f"{table}: missing in {'after' if table in s0 else 'before'}", file=out)
            continue
        p0, p1 = os.path.join(before, table), os.path.join(after, table)
        with open(p0, "rb") as f0, open(p1, "rb") as f1:
            same = f0.read() == f1.read()
        if same:
            counts["identical"] += 1
            print(f"{table}: identical", file=out)
            continue
        counts["differ"] += 1
        lines = list(diff_cells(_read(p0), _read(p1)))
        if not lines:  # the same cells, other bytes (line endings, quoting)
            lines = ["the same cells, different bytes (quoting or line endings)"]
        print(f"{table}: DIFFERS ({len(lines)} difference{'s' if len(lines) != 1 else ''})", file=out)
        for line in lines[:max_cells]:
            print(f"  {line}", file=out)
        if len(lines) > max_cells:
            print(f"  ... and {len(lines) - max_cells} more", file=out)
    print(f"{counts['identical']} identical, {counts['differ']} differ, {counts['missing']} missing on one side",
          file=out)
    return 0 if counts["differ"] == 0 and counts["missing"] == 0 else 1


def main(argv: list[str] | None = None, out=sys.stdout) -> int:
    parser = argparse.ArgumentParser(prog="python scripts/compare_tables.py", description=__doc__.splitlines()[0])
    parser.add_argument("before", help="a reproduce run folder (<out>/<timestamp>) or its --out folder")
    parser.add_argument("after", help="the same, for the run to compare with")
    parser.add_argument("--max-cells", type=int, default=50, help="differences listed per table (default 50)")
    args = parser.parse_args(argv)
    try:
        before, after = resolve_run(args.before), resolve_run(args.after)
    except BadArgument as exc:
        print(f"compare_tables: {exc}", file=sys.stderr)
        return 2
    return compare(before, after, out=out, max_cells=max(1, args.max_cells))


if __name__ == "__main__":
    sys.exit(main())
