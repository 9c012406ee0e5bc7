"""``make bench`` = ``python -m benchmarks.bench``: jaxal against a Python loop, NumPy and pymdptoolbox, in ONE run.

Run from the repository root (the harness and the NumPy references in reference/ are part of the checkout, not of
the installed package); the outputs go under the current directory, or ``--out``.

    python -m benchmarks.bench                 # the full bench (paper settings), a few minutes on 2 idle cores
    python -m benchmarks.bench --quick         # fewer repetitions and runs, the paper's shapes: a smoke check
    python -m benchmarks.bench --tiny          # tiny loops and counts (tests/test_bench.py); numbers mean nothing
    python -m benchmarks.bench --only vi,reirl # a subset of the groups (benchmarks.plans.GROUPS)
    python -m benchmarks.bench --out DIR       # where latest.json, latest.md and scaling.png go (default bench/)

Every row that compares two things measures both in this run, after one warm-up call of each, ALTERNATING
(ours, theirs, ours, theirs, ...), and reports medians; the machine's load changes over minutes, and alternation
exposes both sides to the same load. ``ratio`` = their seconds / our seconds (> 1: jaxal is faster). Floor rows
(``floor_<row>``) compare a row with the machine's own limits instead: ``vs_seconds`` is the floor
max(flops / matmul rate, bytes / copy bandwidth) with the flops and bytes counted from the shapes (benchmarks/cost.py)
and the rates measured in the same run, and ``ratio`` = achieved / floor (>= 1; how many times slower than the
floor). docs/bench.md describes every row. Nothing here is hard-coded from an earlier run: it measures whatever the
code is.

This module is the entry point only; ``benchmarks.cli`` is the command line (the package's docstring lists the
other modules).
"""

from __future__ import annotations

import sys

from benchmarks.cli import main

if __name__ == "__main__":
    sys.exit(main())
