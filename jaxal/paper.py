"""The paper's reported values (``jaxal/paper_values.csv``) and the verdict that sets jaxal's tables beside them.

``paper_values.csv`` holds every cell of the paper's Tables I-IV (and the one number its text gives for Fig. 5),
one row per (table, method, column, metric) with the paper's mean and sd, the number of repetitions behind them,
the decimals the paper prints and where the cell is (table, row, column). It ships inside the package.

What "matches" means (one rule for every table, stated in each table's footnote and in docs/design.md 5): jaxal's
mean is *within* the paper's band when |jaxal mean - paper mean| <= max(paper sd, half a unit of the paper's last
printed decimal). The paper's sd is the spread of its own repetitions, so a mean inside it is one the paper's
runs could have produced; the half unit keeps a printed 0.00 sd (Optimal) from demanding more digits than the
paper gives. The difference jaxal - paper is printed beside every verdict, so a reader sees by how much.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterable
from functools import cache
from typing import NamedTuple

PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "paper_values.csv")
HEADER = ("table", "method", "column", "metric", "mean", "sd", "n", "decimals", "source")
WITHIN, OUTSIDE = "within", "outside"
# The columns a table's CSV gains where it has a paper reference (after its own columns).
CSV_COLUMNS = ("paper_table", "paper_mean", "paper_sd", "paper_n", "verdict", "paper_source")

RULE = ("*within*: jaxal's mean lies in the paper's band, its mean +- its sd (at least +- half a unit of its last "
        "printed decimal); the number in brackets is jaxal's mean minus the paper's")


class PaperCell(NamedTuple):
    """One reported cell: mean and sd over ``n`` repetitions, printed with ``decimals`` digits."""

    table: str
    method: str
    column: str
    metric: str
    mean: float
    sd: float
    n: int
    decimals: int
    source: str

    @property
    def half_width(self) -> float:
        """The band's half width: the paper's sd, at least half a unit of its last printed decimal."""
        return max(self.sd, 0.5 * 10.0 ** -self.decimals)


@cache
def cells() -> dict[tuple[str, str, str, str], PaperCell]:
    """(table, method, column, metric) -> the paper's cell, read once from ``paper_values.csv``."""
    with open(PATH, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        if tuple(reader.fieldnames or ()) != HEADER:
            raise ValueError(f"{PATH}: header {reader.fieldnames}, expected {list(HEADER)}")
        out = {}
        for r in reader:
            cell = PaperCell(r["table"], r["method"], r["column"], r["metric"], float(r["mean"]), float(r["sd"]),
                             int(r["n"]), int(r["decimals"]), r["source"])
            key = cell[:4]
            if key in out:
                raise ValueError(f"{PATH}: {key} appears twice")
            out[key] = cell
    return out


def lookup(table: str, method: str, column: str, metric: str) -> PaperCell | None:
    return cells().get((table, method, column, metric))


def verdict(mean: float, cell: PaperCell) -> str:
    """``within`` when jaxal's ``mean`` lies in the paper's band (module docstring), else ``outside``; a
    non-finite mean is outside."""
    if not math.isfinite(mean):
        return OUTSIDE
    # A relative slack of 1e-9 so that a mean printed as the band's edge is not refused by a rounding error.
    return WITHIN if abs(mean - cell.mean) <= cell.half_width * (1 + 1e-9) + 1e-12 else OUTSIDE


def verdict_text(mean: float, cell: PaperCell, digits: int) -> str:
    """The Markdown cell: the verdict and the signed difference, e.g. ``within (-0.69)``."""
    diff = mean - cell.mean
    shown = f"{diff:+.{digits}f}" if math.isfinite(diff) else "n/a"
    return f"{verdict(mean, cell)} ({shown})"


def summary(verdicts: Iterable[tuple[str, str]], table: str) -> str:
    """One line per table from its (method, verdict) pairs: ``Table I: Proposed 3/3, Optimal 3/3 cells within
    the paper's band``."""
    counts: dict[str, list[int]] = {}
    for method, v in verdicts:
        c = counts.setdefault(method, [0, 0])
        c[0] += v == WITHIN
        c[1] += 1
    if not counts:
        return f"{label(table)}: no cell with a paper value in this run"
    parts = ", ".join(f"{m} {w}/{n}" for m, (w, n) in counts.items())
    return f"{label(table)}: {parts} cells within the paper's band"


def label(table: str) -> str:
    """``I`` -> ``Table I``; a figure's name stays as it is (``Fig. 5``)."""
    return table if table.startswith("Fig") else f"Table {table}"


def summaries_from_csv(path: str) -> list[str]:
    """The summary line of each paper table whose cells a written table CSV carries (``paper_table`` and
    ``verdict`` columns); [] for a table without them."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    tables: dict[str, list[tuple[str, str]]] = {}
    for r in rows:
        if r.get("paper_table"):
            tables.setdefault(r["paper_table"], []).append((r["method"], r["verdict"]))
    return [summary(v, t) for t, v in tables.items()]
