"""Outputs: long-form tables (CSV and Markdown), results.json, and the paper-layout console tables.

Every file is written atomically (``jaxal.io``: a temporary file in the same folder, then ``os.replace``), so a
run killed at any point leaves the previous complete file or none, never a truncated one.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from jaxal import paper
from jaxal.io import atomic_write, save_figure  # noqa: F401  (re-exported: the writers of every output)

CSV_HEADER = ("method", "condition", "metric", "mean", "sd", "n")
# per_repetition.csv: one row per condition, method, swept value, repetition and metric (pandas reads it as is).
PER_REPETITION_NAME = "per_repetition.csv"
PER_REPETITION_HEADER = ("condition", "method", "n_paired", "repetition", "metric", "value")


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(float(x)) else None


def summarise(values: np.ndarray) -> tuple[float, float, int]:
    """Mean and sample sd (ddof=1; 0 for a single value) of the finite entries."""
    v = np.asarray(values, np.float64).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return float("nan"), float("nan"), 0
    sd = float(np.std(v, ddof=1)) if v.size > 1 else 0.0
    return float(np.mean(v)), sd, int(v.size)


def long_rows(
    metrics: dict, methods: Sequence[str], conditions: Sequence[str], names: Iterable[str],
    include: np.ndarray | None = None, columns: Sequence[dict] | None = None,
) -> list[dict]:
    """Tidy rows ``method, condition, metric, mean, sd, n`` from metrics shaped [C, M, n_reps].

    ``include`` [C, M] bool leaves out combinations without a meaning (Optimal where there is no truth).
    ``columns[c]`` adds condition c's own columns after ``n`` (a sweep's variables, each in its own column).
    """
    rows = []
    for name in names:
        arr = np.asarray(metrics[name])
        for mi, method in enumerate(methods):
            for ci, cond in enumerate(conditions):
                if include is not None and not include[ci, mi]:
                    continue
                mean, sd, n = summarise(arr[ci, mi])
                extra = columns[ci] if columns is not None else {}
                rows.append(dict(method=method, condition=cond, metric=name, mean=mean, sd=sd, n=n, **extra))
    return rows


def rows_to_csv(rows: list[dict]) -> str:
    """``CSV_HEADER`` and the rows; columns beyond it (a sweep's variables) follow ``n``."""
    extra = [k for k in (rows[0] if rows else {}) if k not in CSV_HEADER and not k.startswith("_")]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([*CSV_HEADER, *extra])
    for r in rows:
        writer.writerow([r["method"], r["condition"], r["metric"], f"{r['mean']:.6g}", f"{r['sd']:.6g}", r["n"],
                         *(r[k] for k in extra)])
    return buf.getvalue()


def _value(v) -> str:
    """A per-repetition value as text that reads back exactly (repr of the float; ``nan`` and ``inf`` as such)."""
    if isinstance(v, np.bool_ | bool):
        return str(int(v))
    if isinstance(v, np.integer | int):
        return str(int(v))
    return repr(float(v))


def per_repetition_csv(metrics: dict, conditions: Sequence[str], methods: Sequence[str], sweep: Sequence[int],
                       include: np.ndarray | None = None, unpaired: Sequence[int] | None = None) -> str:
    """``PER_REPETITION_HEADER`` rows from metrics shaped [C, M, n_sweep, n_reps], the domain's own condition
    labels (not a sweep's combined ones) and the swept numbers of paired samples; ``include`` [C, M] bool leaves
    out combinations without a meaning, as in the tables ([C, M, n_sweep]: per sweep point). ``unpaired``: each
    sweep point's number of unpaired samples (a run that couples them, docs/alignment.md), written as a last
    column ``n_unpaired`` (a further column, as ``jaxal.collect`` stacks them)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow((*PER_REPETITION_HEADER, *(("n_unpaired",) if unpaired is not None else ())))
    for ci, cond in enumerate(conditions):
        for mi, method in enumerate(methods):
            if include is not None and not np.any(include[ci, mi]):
                continue
            for si, n_paired in enumerate(sweep):
                if include is not None and np.ndim(include) == 3 and not include[ci, mi, si]:
                    continue
                more = [int(unpaired[si])] if unpaired is not None else []
                for name, arr in metrics.items():
                    for r, v in enumerate(np.asarray(arr)[ci, mi, si]):
                        writer.writerow([cond, method, int(n_paired), r, name, _value(v), *more])
    return buf.getvalue()


def with_paper(rows: list[dict], ref, method_names: dict[str, str] | None = None) -> list[dict]:
    """The rows with the paper's cell beside each (``paper.CSV_COLUMNS``; empty where the paper has none).

    ``ref`` is the table's ``PaperRef`` (None: the rows as they are); ``method_names`` maps a row's method label
    back to jaxal's method name where the table relabels them (``TableSpec.method_labels`` inverted). Where no
    row has a paper cell (a run of other conditions) the rows stay as they are, ``CSV_HEADER`` exactly.
    """
    if ref is None:
        return rows
    names = method_names or {}
    out = []
    for r in rows:
        column = ref.columns.get(r["condition"])
        cell = None if column is None else paper.lookup(ref.table, names.get(r["method"], r["method"]), column,
                                                        r["metric"])
        extra = dict.fromkeys(paper.CSV_COLUMNS, "")
        if cell is not None:
            extra.update(paper_table=cell.table, paper_mean=f"{cell.mean:g}", paper_sd=f"{cell.sd:g}", paper_n=cell.n,
                         verdict=paper.verdict(r["mean"], cell), paper_source=cell.source)
        out.append({**r, **extra, "_paper": cell})
    return out if any(r["_paper"] is not None for r in out) else rows


def paper_layout(rows: list[dict], title: str, metric_labels: dict[str, str], digits: int = 2, ref=None,
                 note: str | None = None, order: Sequence[str] | None = None) -> str:
    """A Markdown table in the paper's layout: rows "<method> (mean)" / "<method> (sd)", a column per
    condition (and per metric when a table has several, e.g. Table II's x and y).

    Rows that carry the paper's cells (``with_paper``) add, under their method, the paper's mean and sd and a
    verdict per cell, then the table's summary line, the rule behind the verdicts and ``note``, the reading.
    ``order``: the conditions' column order (the run's labels), else the rows' order; a condition without rows
    has no column either way.
    """
    methods = list(dict.fromkeys(r["method"] for r in rows))
    conditions = list(dict.fromkeys(r["condition"] for r in rows))
    if order is not None:
        conditions = [c for c in order if c in set(conditions)]
    metric_names = list(dict.fromkeys(r["metric"] for r in rows))
    index = {(r["method"], r["condition"], r["metric"]): r for r in rows}
    columns = [(c, m) for c in conditions for m in metric_names]
    if len(metric_names) == 1:
        header = [str(c) for c in conditions]
    else:
        header = [f"{c} {metric_labels.get(m, m)}" for c, m in columns]
    lines = [f"**{title}**", "", "| | " + " | ".join(header) + " |", "|---|" + "---|" * len(header)]
    verdicts = []
    for method in methods:
        for stat in ("mean", "sd"):
            cells = []
            for c, m in columns:
                r = index.get((method, c, m))
                cells.append("" if r is None or not math.isfinite(r[stat]) else f"{r[stat]:.{digits}f}")
            lines.append(f"| {method} ({stat}) | " + " | ".join(cells) + " |")
        found = [index.get((method, c, m), {}).get("_paper") for c, m in columns]
        if any(cell is not None for cell in found):
            for stat in ("mean", "sd"):
                lines.append(f"| {method}, paper ({stat}) | " + " | ".join(
                    "" if cell is None else f"{getattr(cell, stat):.{cell.decimals}f}" for cell in found) + " |")
            shown = []
            for (c, m), cell in zip(columns, found, strict=True):
                if cell is None:
                    shown.append("")
                    continue
                mean = index[(method, c, m)]["mean"]
                verdicts.append((method, paper.verdict(mean, cell)))
                shown.append(paper.verdict_text(mean, cell, digits))
            lines.append(f"| {method} vs paper | " + " | ".join(shown) + " |")
    tail = []
    if ref is not None:
        tail.append(paper.summary(verdicts, ref.table) + ("." if verdicts else
                    " (its conditions or settings are not the paper's)."))
        if verdicts:
            tail.append(f"Paper rows: the paper's {paper.label(ref.table)} (jaxal/paper_values.csv; each cell's "
                        f"source in the CSV's `paper_source`). {paper.RULE}. Rows without paper values are methods "
                        "the paper does not report.")
    if note:
        tail.append(f"Reading: {note}")
    if tail:
        lines += ["", *"\n\n".join(tail).split("\n")]
    return "\n".join(lines) + "\n"


def write_table(out_dir: str, name: str, rows: list[dict], title: str, metric_labels: dict[str, str],
                digits: int = 2, ref=None, note: str | None = None, order: Sequence[str] | None = None) -> str:
    """Write ``<name>.csv`` (long form, with the paper's columns where ``rows`` carry them) and ``<name>.md``
    (paper layout, columns in ``order``); return the Markdown."""
    md = paper_layout(rows, title, metric_labels, digits, ref, note, order)
    atomic_write(os.path.join(out_dir, f"{name}.csv"), rows_to_csv(rows))
    atomic_write(os.path.join(out_dir, f"{name}.md"), md)
    return md


# What each count of results.json's ``summary`` means, for the console and REPORT.md (docs/reference.md,
# "Degenerate data").
DIAGNOSTICS = {
    "lscde_fallbacks": "demonstration samples with no LSCDE kernel mass near them, mapped to their nearest centre "
                       "instead of by eq. 7",
    "lscde_all_alpha_zero": "LSCDE fits whose weights alpha are all 0 (every factorisation failed)",
    "reirl_nonfinite_steps": "REIRL steps refused because they overflowed",
    "constant_rewards": "learned rewards that are constant (every state tied for the highest)",
    "argmax_unstable": "learned rewards whose highest state(s) still changed in the second half of REIRL's "
                       "iterations (not settled; raise reirl.n_iters)",
    "vi_residual_max": "the largest change of the values in value iteration's last sweep, in the units of the "
                       "unnormalised R_hat (it stops below vi.tol times the largest value, so a few units can be "
                       "converged when the values are large)",
    "sigma_at_edge": "LSCDE fits whose cross-validated sigma is an end of lscde.sigma_grid (a wider grid could fit "
                     "better)",
    "lambda_at_edge": "LSCDE fits whose cross-validated lambda is an end of lscde.lambda_grid",
}
# REIRL's stop reasons (``jaxal.core.reirl.STOP_REASONS``) in words (docs/convergence.md).
STOP_WORDS = {
    "cap": "ran up to the iteration cap reirl.n_iters",
    "gradient": "converged (its gradient fell below reirl.tol: a bounded dual's maximiser)",
    "direction": "stopped when theta's direction had settled (reirl.direction_tol: an unbounded dual, whose theta "
                 "grows without changing the policy)",
}


def convergence_text(c: dict) -> str:
    """``runner.convergence``'s counts in words (REIRL's iterations and why it stopped, value iteration's sweeps)."""
    parts = []
    if "reirl_iters" in c:
        it, why = c["reirl_iters"], c["reirl_stop_reasons"]
        stops = "; ".join(f"{v} {STOP_WORDS.get(k, k)}" for k, v in why.items())
        parts.append(f"REIRL (the reward estimator) ran a median of {it['median']:g} iterations (max {it['max']}); "
                     f"of its runs, {stops}")
        if "reward_scale" in c:
            sc = c["reward_scale"]
            parts.append(f"The reward's scale is defined in {sc['defined']} of {sc['defined'] + sc['direction_only']} "
                         "runs (a bounded dual's maximiser); the others are reported by theta's direction only")
    if "vi_sweeps" in c:
        parts.append(f"Value iteration ran a median of {c['vi_sweeps']['median']:g} sweeps "
                     f"(max {c['vi_sweeps']['max']})")
    return ". ".join(parts) or "no convergence counts"


def diagnostics_lines(summary: dict) -> list[str]:
    """One line per count of results.json's ``summary``, its meaning in words (``DIAGNOSTICS``); counts without a
    known meaning (a domain's own) keep their key."""
    lines = []
    for key, value in summary.items():
        if isinstance(value, dict | list):
            continue
        shown = f"{value:.3g}" if isinstance(value, float) else str(value)
        lines.append(f"{shown}: {DIAGNOSTICS[key]} (`{key}`)" if key in DIAGNOSTICS else f"`{key}`: {shown}")
    return lines


def jsonable(obj: Any) -> Any:
    """Nested containers of arrays -> JSON types; non-finite floats become null (never NaN in the JSON)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.bool_ | bool):
        return bool(obj)
    if isinstance(obj, np.integer | int):
        return int(obj)
    if isinstance(obj, np.floating | float):
        return _finite(obj)
    return obj


def write_json(path: str, data: dict) -> None:
    atomic_write(path, json.dumps(jsonable(data), indent=1, allow_nan=False) + "\n")
