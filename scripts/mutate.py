"""Mutation testing of the engine and domain modules within a time budget (``make mutate``; not part of ``make test``).

mutmut (2.x) supplies the mutation operators (``mutmut.list_mutations`` / ``mutmut.mutate``: flipped operators and
comparisons, changed numbers and constants, dropped arguments, ...). This driver samples mutants at random (a fixed
seed) from the modules' code, leaving out what no test of the science should be asked to see (figures, plots,
config validation, docstrings), applies each to a scratch copy of the repository (the working tree is never
touched), runs a fast subset of the tests there, and counts the mutant killed when they fail. It stops at the
time budget and lists the mutants that survived: each is a change of the code that no test in the subset noticed.

    python scripts/mutate.py --budget-s 900 --seed 0 [--modules ...] [--tests ...]
"""

from __future__ import annotations

import argparse
import ast
import difflib
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time

MODULES = ("jaxal/experiment.py", "jaxal/core/metrics.py", "jaxal/core/dpg.py", "jaxal/domains/grid3d2d.py",
           *(f"jaxal/domains/linkarms/{m}.py" for m in ("geometry", "transitions", "pairs", "config", "params",
                                                          "domain", "plots")),
           *(f"jaxal/domains/mc2pendulum/{m}.py" for m in ("dynamics", "lattices", "trajectories", "pairs", "task",
                                                             "copdac", "domain")))
TESTS = ("tests/test_engine_reference.py", "tests/test_dpg_episode.py", "tests/test_dpg.py",
         "tests/test_devices.py::test_devices__cpu_shards_run_in_turn_where_cores_are_too_few",
         "tests/test_cli.py::test_cli__tables_are_the_per_repetition_mean_and_sample_sd",
         "tests/test_experiment.py::test_experiment__methods_are_what_their_names_say",
         "tests/test_experiment.py::test_experiment__linear_regression_reaches_each_conditions_goal",
         "tests/test_experiment.py::test_experiment__random_baseline_does_not_find_the_goal",
         "tests/test_experiment.py::test_experiment__optimal_baseline_is_exact")
# Code whose mutants say nothing about the science: drawing, config rules (tests/test_bad_input.py covers
# those), messages.
SKIP_FUNCTIONS = ("figure", "plot", "_draw", "validate", "_check", "_degrees_text", "_conditions_text")


def _function_spans(source: str) -> list[tuple[int, int, str]]:
    """(first line, last line, name) of every function, and the docstrings' lines as "docstring"."""
    spans = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            spans.append((node.lineno, node.end_lineno, node.name))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef | ast.Module) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(getattr(first, "value", None), ast.Constant) and \
                    isinstance(first.value.value, str):
                spans.append((first.lineno, first.end_lineno, "docstring"))
    return spans


def _skipped(line: int, spans) -> bool:
    names = [n for a, b, n in spans if a <= line <= b]
    return any(n == "docstring" or any(k in n for k in SKIP_FUNCTIONS) for n in names)


def candidates(root: str, modules) -> list:
    """Every (module, mutation id) that mutmut offers outside the skipped code."""
    from mutmut import Context, list_mutations

    out = []
    for path in modules:
        source = open(os.path.join(root, path)).read()
        spans = _function_spans(source)
        for mid in list_mutations(Context(source=source, filename=path)):
            if not _skipped(mid.line_number + 1, spans):
                out.append((path, mid))
    return out


def mutated_source(root: str, path: str, mid) -> str:
    from mutmut import Context, mutate

    source = open(os.path.join(root, path)).read()
    new, n = mutate(Context(source=source, filename=path, mutation_id=mid))
    if n != 1:
        raise RuntimeError(f"{path}:{mid.line_number + 1}: {n} mutations applied")
    return new


def _diff(old: str, new: str) -> str:
    lines = [ln for ln in difflib.unified_diff(old.splitlines(), new.splitlines(), lineterm="", n=0)
             if ln[:1] in "+-" and not ln.startswith(("+++", "---"))]
    return " | ".join(ln.strip() for ln in lines)


def copy_repo(root: str, dest: str) -> None:
    """The tracked and untracked (not ignored) files of the repository, as the tests see them."""
    proc = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=root, capture_output=True, text=True)
    if proc.returncode == 0:
        files = proc.stdout.split()
    else:  # not a git checkout (an exported tree): everything but caches
        files = [os.path.relpath(os.path.join(d, f), root) for d, dirs, names in os.walk(root)
                 for f in names if "__pycache__" not in d and ".pytest_cache" not in d]
    for f in files:
        if os.path.isfile(os.path.join(root, f)):
            os.makedirs(os.path.dirname(os.path.join(dest, f)) or dest, exist_ok=True)
            shutil.copy2(os.path.join(root, f), os.path.join(dest, f))


def run_tests(copy: str, tests, timeout: float) -> tuple[str, float]:
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=copy)
    # -n 0: one process (pyproject's addopts ask for two workers; a mutant's subset is small and runs alone)
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-n", "0", *tests]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", time.perf_counter() - t0
    return ("survived" if proc.returncode == 0 else "killed"), time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget-s", type=float, default=900.0, help="stop starting mutants after this many seconds")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-mutants", type=int, default=None)
    ap.add_argument("--start", type=int, default=0, help="skip the first START mutants of the shuffled pool")
    ap.add_argument("--modules", nargs="+", default=list(MODULES))
    ap.add_argument("--tests", nargs="+", default=list(TESTS), help="pytest arguments: the fast subset")
    ap.add_argument("--repo", default=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)

    pool = candidates(args.repo, args.modules)
    random.Random(args.seed).shuffle(pool)
    pool = pool[args.start:]
    if args.max_mutants is not None:
        pool = pool[: args.max_mutants]
    start = time.perf_counter()
    results = []
    with tempfile.TemporaryDirectory(prefix="jaxal-mutate-") as copy:
        copy_repo(args.repo, copy)
        status, base_s = run_tests(copy, args.tests, timeout=args.budget_s)
        print(f"[mutate] unmutated subset: {status} in {base_s:.0f} s; {len(pool)} candidate mutants in "
              f"{len(args.modules)} modules", flush=True)
        if status != "survived":
            print("[mutate] the test subset fails without a mutant: nothing to measure", file=sys.stderr)
            return 1
        for path, mid in pool:
            if time.perf_counter() - start > args.budget_s:
                break
            original = open(os.path.join(copy, path)).read()
            try:
                new = mutated_source(copy, path, mid)
            except Exception as exc:  # noqa: BLE001 - a mutant mutmut cannot apply is skipped, and said
                print(f"[mutate] skipped {path}:{mid.line_number + 1}: {exc}", flush=True)
                continue
            with open(os.path.join(copy, path), "w") as fh:
                fh.write(new)
            try:
                status, secs = run_tests(copy, args.tests, timeout=max(120.0, 4.0 * base_s))
            finally:
                with open(os.path.join(copy, path), "w") as fh:
                    fh.write(original)
            entry = dict(module=path, line=mid.line_number + 1, status=status, seconds=round(secs, 1),
                         change=_diff(original, new))
            results.append(entry)
            print(f"[mutate] {status:8s} {path}:{entry['line']}: {entry['change']}", flush=True)
    n = len(results)
    survived = [r for r in results if r["status"] == "survived"]
    share = len(survived) / n if n else float("nan")
    n_timeout = sum(r["status"] == "timeout" for r in results)
    print(f"[mutate] {n} mutants run (of {len(pool)} candidates, seed {args.seed}): {n - len(survived) - n_timeout} "
          f"killed, {n_timeout} timed out (not counted as killed), {len(survived)} survived ({100 * share:.0f} %)")
    for r in survived:
        print(f"  survived {r['module']}:{r['line']}: {r['change']}")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(dict(seed=args.seed, tests=args.tests, modules=args.modules, candidates=len(pool),
                           results=results, survived_share=share), fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
