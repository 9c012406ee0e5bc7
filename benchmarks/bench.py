"""``make bench`` = ``python -m benchmarks.bench``: jaxal against a Python loop, NumPy and pymdptoolbox, in ONE run.

Run from the repository root (the harness and the NumPy references in tests/reference/ are part of the checkout,
not of the installed package); the outputs go under the current directory, or ``--out``.

    python -m benchmarks.bench                 # the full bench (paper settings), a few minutes on 2 idle cores
    python -m benchmarks.bench --quick         # fewer repetitions and runs, the paper's shapes: a smoke check
    python -m benchmarks.bench --tiny          # tiny loops and counts (tests/test_bench.py); numbers mean nothing
    python -m benchmarks.bench --only vi,reirl # a subset of the groups (GROUPS below)
    python -m benchmarks.bench --out DIR       # where latest.json, latest.md and scaling.png go (default bench/)

Every row that compares two things measures both in this run, after one warm-up call of each, ALTERNATING
(ours, theirs, ours, theirs, ...), and reports medians; the machine's load changes over minutes, and alternation
exposes both sides to the same load. ``ratio`` = their seconds / our seconds (> 1: jaxal is faster). Floor rows
(``floor_<row>``) compare a row with the machine's own limits instead: ``vs_seconds`` is the floor
max(flops / matmul rate, bytes / copy bandwidth) with the flops and bytes counted from the shapes below and the
rates measured in the same run, and ``ratio`` = achieved / floor (>= 1; how many times slower than the floor).
docs/bench.md describes every row. Nothing here is hard-coded from an earlier run: it measures whatever the code is.

The NumPy references (tests/reference/) are timed with single-threaded BLAS, as grid_ref's docstring asks:
the variables are set below before NumPy is imported (jaxlib's LAPACK kernels, eigh included, call SciPy's
OpenBLAS and so run single-threaded too). jaxal's XLA code keeps its own thread pool (both cores).
"""

from __future__ import annotations

import os
import sys

_BLAS_VARS = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
              "NUMEXPR_NUM_THREADS")
_USER_ENV = {k: os.environ.get(k) for k in _BLAS_VARS}  # restored for the cold CLI subprocess
_NUMPY_FIRST = "numpy" in sys.modules  # then the pinning below comes too late (recorded in the machine info)
for _var in _BLAS_VARS:
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import contextlib  # noqa: E402
import copy  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from importlib import metadata  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxal import config, experiment, progress, report, rules  # noqa: E402
from jaxal.core import lscde, mce, mdp, reirl  # noqa: E402
from jaxal.domains import grid3d2d  # noqa: E402
from jaxal.paths import CONFIG_DIR  # noqa: E402
from tests.reference import grid_ref, lscde_ref, reirl_ref  # noqa: E402

# The checkout this file lives in (benchmarks/ is not installed): git revision, cwd of the CLI subprocesses.
REPO_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

GROUPS = ("grid", "cold", "table3", "vi", "lscde", "reirl", "mce", "peers", "scaling", "converged")
REQUIRED_IDS = ("grid_batch_vs_loop", "grid_batch_vs_numpy", "grid_cold_s", "vi20_s", "lscde20_vs_numpy",
                "reirl_vs_numpy", "floor_grid_batch", "floor_lscde20", "floor_reirl")
ROW_KEYS = ("id", "seconds", "vs", "vs_seconds", "ratio")
PAPER_GOALS = ((7, 7, 7), (12, 12, 3), (12, 12, 12))
FLOOR = "floor: max(flops / matmul rate, bytes / copy rate)"
REIRL_METHODS = ("Proposed", "Optimal", "Random")  # the paper's three methods: 3 goals x 3 = 9 REIRL instances


# ---------------------------------------------------------------------------------------------------------
# Plans: what each mode runs


@dataclass(frozen=True)
class Plan:
    name: str
    runs: int  # timed runs per row after the warm-up (medians)
    n_reps: int  # repetitions of the grid batch (row 1)
    loop_reps: int  # repetitions the Python loops run (their per-repetition cost is scaled to n_reps)
    numpy_reps: int  # repetitions (x 3 goals) of the float64 NumPy reference per run
    grid: dict  # config sections on top of the paper's settings (the grid stays 15 x 15 as grid_ref needs)
    methods: tuple | None  # None: the default method list
    table3_sweep: tuple | None  # None: skipped
    table3_reps: int
    cold_runs: int  # CLI subprocesses: the 1st with an empty compilation cache, the 2nd with that cache
    vi_shape: tuple
    vi_goals: int
    lscde_n: int  # paired samples (= kernels)
    lscde_grids: tuple | None  # (sigma_grid, lambda_grid); None: the paper's 9 x 9
    lscde_reps: int
    scaling_reps: tuple
    scaling_grids: tuple  # (agent side, expert shape, repetitions, runs)
    big_runs: int  # runs of scaling points with more than 20 repetitions (no warm-up: each is minutes)
    cond_loop: bool  # also time the loop over repetitions x conditions (one more compile and 3 builds)
    share_cache: bool  # the cold CLI run goes first and this process then reuses its compilation cache
    budget_s: float  # a scaling point whose one run is predicted to take longer is skipped (0: no limit)
    matmul_n: int
    copy_mib: int


# The grid rows run the five methods grid_ref implements, so they stay comparable with it and with earlier runs; the
# per-dimension search beyond eq. 5 has its own rows (lscde20_per_dim, floor_lscde20_per_dim).
GRID_METHODS = tuple(m for m in config.METHODS if m != "Proposed (per-dim)")
FULL = Plan(
    name="full", runs=5, n_reps=20, loop_reps=20, numpy_reps=1, grid={}, methods=GRID_METHODS,
    table3_sweep=(10, 25, 50, 100, 150, 200), table3_reps=20, cold_runs=2, vi_shape=(15, 15, 15), vi_goals=20,
    lscde_n=100, lscde_grids=None, lscde_reps=20, scaling_reps=(1, 5, 20, 80, 320),
    scaling_grids=((15, (15, 15, 15), 5, 5), (30, (30, 30, 30), 2, 3), (60, (60, 60, 15), 1, 1)), big_runs=1,
    cond_loop=True, share_cache=False, budget_s=300.0, matmul_n=2048, copy_mib=256,
)
QUICK = dataclasses.replace(
    FULL, name="quick", runs=2, n_reps=5, loop_reps=5, table3_sweep=(10, 100, 200), table3_reps=5, cold_runs=1,
    vi_goals=5, lscde_reps=5, scaling_reps=(1, 5), scaling_grids=((15, (15, 15, 15), 5, 2), (30, (30, 30, 30), 2, 1)),
    matmul_n=1024, copy_mib=64,
)
# Paper shapes (15 x 15 agent, 3 goals, so grid_ref runs the same problem) with short loops and small counts.
TINY_GRID = {
    "domain": {"n_paired": 20, "n_demos": 5, "horizon": 10},
    "lscde": {"n_kernels": 20, "sigma_grid": [0.3, 1.0, 3.0], "lambda_grid": [0.01, 0.1, 1.0]},
    "reirl": {"n_samples": 100},  # the paper's cap: REIRL stops by its own rules, as a real run does
    "irl": {"mce_n_iters": 40},
    "vi": {"n_sweeps": 100},
}
TINY = dataclasses.replace(
    FULL, name="tiny", runs=2, n_reps=2, loop_reps=1, grid=TINY_GRID, methods=("Random",), table3_sweep=None,
    table3_reps=2, cold_runs=1, vi_shape=(7, 7, 7), vi_goals=3, lscde_n=20,
    lscde_grids=((0.3, 1.0, 3.0), (0.01, 0.1, 1.0)), lscde_reps=3, scaling_reps=(1, 2),
    scaling_grids=((15, (15, 15, 15), 2, 2),), cond_loop=False, share_cache=True, budget_s=0.0, matmul_n=2048,
    copy_mib=8,
)
PLANS = {"full": FULL, "quick": QUICK, "tiny": TINY}


# ---------------------------------------------------------------------------------------------------------
# Timing


def _log(msg: str) -> None:
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


def _wait(out) -> None:
    if out is not None:
        jax.block_until_ready(out)


def _seconds(fn: Callable) -> float:
    t0 = time.perf_counter()
    _wait(fn())
    return time.perf_counter() - t0


def alternate(fns: dict[str, Callable], runs: int, warmup: bool | tuple = True) -> dict[str, list[float]]:
    """Time each zero-argument function ``runs`` times, alternating between them, after one warm-up call each
    (``warmup``: all, none, or the names to warm up, when the others were warmed up already)."""
    warm = tuple(fns) if warmup is True else () if warmup is False else warmup
    for name in warm:
        _wait(fns[name]())
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(runs):
        for name, fn in fns.items():
            times[name].append(_seconds(fn))
    return times


def med(xs) -> float:
    return float(statistics.median(xs))


class Bench:
    """Collects rows (the 5 keys of the JSON schema plus runs, a short label and a note)."""

    def __init__(self, plan: Plan):
        self.plan = plan
        self.rows: list[dict] = []
        self.shared: dict = {}  # results later rows reuse (compiled batches, counts, medians)
        self.groups: tuple = GROUPS

    def add(self, id_: str, seconds, vs=None, vs_seconds=None, ratio=None, *, what: str = "", note: str = "",
            runs=None, **extra) -> dict:
        if ratio is None and seconds is not None and vs_seconds is not None and seconds > 0:
            ratio = vs_seconds / seconds
        row = {"id": id_, "seconds": seconds, "vs": vs, "vs_seconds": vs_seconds, "ratio": ratio, "runs": runs,
               "what": what, "note": note, **extra}
        self.rows.append(row)
        shown = "" if ratio is None else f" ratio {ratio:.3g}"
        _log(f"{id_}: {_fmt(seconds)} s" + ("" if vs_seconds is None else f" vs {_fmt(vs_seconds)} s") + shown)
        return row

    def skip(self, id_: str, why: str, what: str = "") -> None:
        self.add(id_, None, what=what, note=f"skipped: {why}", runs=0)


# ---------------------------------------------------------------------------------------------------------
# Settings and domains


def grid_settings(plan: Plan, n_reps: int | None = None, **over) -> config.Settings:
    """The paper's grid settings (with the plan's sections) through ``config.load``; ``over``: 'section.key'."""
    cfg = _grid_cfg(plan, n_reps)
    for key, value in over.items():
        section, name = key.split(".", 1)
        cfg.setdefault(section, {})[name] = value
    return config.load(cfg)


def _grid_cfg(plan: Plan, n_reps: int | None = None) -> dict:
    cfg = copy.deepcopy(plan.grid)
    cfg.setdefault("domain", {})["name"] = "grid3d2d"
    exp = cfg.setdefault("experiment", {})
    exp.update(figures=False, n_reps=n_reps or plan.n_reps)
    if plan.methods is not None:
        exp["methods"] = list(plan.methods)
    return cfg


def _hydra_overrides(cfg: dict) -> list[str]:
    """The config dict as Hydra command-line overrides (for the CLI subprocess)."""
    out = []
    for section, values in cfg.items():
        if section == "domain":
            values = {k: v for k, v in values.items() if k != "name"}
        for key, value in values.items():
            if section == "experiment" and key == "figures":
                continue  # a user's run draws the figures
            out.append(f"{section}.{key}={json.dumps(value, separators=(',', ':'))}")
    return out


def ref_settings(s: config.Settings) -> grid_ref.Settings:
    """grid_ref's settings for the same problem as jaxal's settings ``s``."""
    return grid_ref.Settings(
        gamma=s.reirl.gamma, epsilon=s.reirl.epsilon, horizon=s.domain.horizon, n_demos=s.domain.n_demos,
        n_samples=s.reirl.n_samples, max_kernels=s.lscde.n_kernels, n_folds=s.lscde.n_folds,
        sigma_grid=tuple(s.lscde.sigma_grid), lambda_grid=tuple(s.lscde.lambda_grid),
        mask_heldout_centres=s.lscde.cv_mask_heldout_centres, reirl_step=s.reirl.step_size,
        reirl_iters=s.reirl.n_iters, reirl_backtracks=s.reirl.max_backtracks, vi_sweeps=s.vi.n_sweeps,
    )


def dynamic(s: config.Settings):
    return jax.tree.map(jnp.asarray, config.hypers(s))


def compile_batch(dom, s: config.Settings, n_reps: int, max_batch: int | None = None, repetitions: str | None = None):
    """(run() -> outputs, compile seconds) of the batch over ``n_reps`` repetition keys as ``run_batch`` runs it
    (``experiment.compile_batch``): compiled once for a chunk of keys (``max_batch`` caps it, else
    ``progress.chunk_size``), called once per chunk, each chunk's outputs brought to the host and logged;
    ``repetitions`` sets ``experiment.repetitions`` (loop or vmap)."""
    exp = dataclasses.replace(s.experiment, n_reps=n_reps)
    if max_batch is not None:
        exp = dataclasses.replace(exp, max_batch=max_batch)
    if repetitions is not None:
        exp = dataclasses.replace(exp, repetitions=repetitions)
    s = dataclasses.replace(s, experiment=exp)
    batch = experiment.compile_batch(dom, s, config.hypers(s))
    return batch.run, batch.compile_s


def compile_one(dom, s: config.Settings):
    """(compiled jit(make_repetition), compile seconds): Algorithm 1 for one repetition key."""
    dyn = dynamic(s)
    key = experiment.repetition_keys(0, 1)[0]
    t0 = time.perf_counter()
    one = jax.jit(experiment.make_repetition(dom, s), compiler_options=experiment.compiler_options())
    compiled = one.lower(dom.params, dyn, key).compile()
    return compiled, time.perf_counter() - t0


def _build(s: config.Settings):
    t0 = time.perf_counter()
    dom = grid3d2d.build(s)
    jax.block_until_ready(dom.params)
    return dom, time.perf_counter() - t0


@contextlib.contextmanager
def count_reirl_candidates():
    """Count the line-search candidates reirl_ref evaluates (one soft-threshold each) and the iterations it ran
    (its own count, ``info["n_iters"]``: with a stopping rule that is not ``n_iters``)."""
    counts = {"candidates": 0, "iterations": 0, "instances": 0}
    st, pgn, run = reirl_ref.soft_threshold, reirl_ref.prox_grad_norm, reirl_ref.reirl

    def counting_st(z, tau):
        counts["candidates"] += 1
        return st(z, tau)

    def counting_pgn(*args, **kwargs):
        counts["candidates"] -= 1  # the reported residual's soft-threshold is not a candidate
        return pgn(*args, **kwargs)

    def counting_reirl(*args, return_info=False, **kwargs):
        theta, info = run(*args, return_info=True, **kwargs)
        counts["instances"] += 1
        counts["iterations"] += info["n_iters"]
        return (theta, info) if return_info else theta

    reirl_ref.soft_threshold, reirl_ref.prox_grad_norm, reirl_ref.reirl = counting_st, counting_pgn, counting_reirl
    try:
        yield counts
    finally:
        reirl_ref.soft_threshold, reirl_ref.prox_grad_norm, reirl_ref.reirl = st, pgn, run


# ---------------------------------------------------------------------------------------------------------
# Floor counts (row 6). Flops count a multiply, an add, a comparison or an exp as one; bytes count what must
# cross memory at least once (inputs read once, outputs written once). Both are lower bounds of the work;
# the floor in seconds is max(flops / matmul rate, bytes / copy bandwidth), with both rates measured below.


def reirl_flops(n: int, k: int, iters: float, candidates: float) -> float:
    """REIRL instances against F [N, K] that ran ``iters`` iterations and evaluated ``candidates`` line-search
    candidates in all (the run's own counts, ``reirl_work``): per iteration the gradient F^T softmax(F y) (2NK,
    softmax ~4N, K; F y is carried, a combination of F theta and F theta_prev), per candidate the prox step (5K),
    F cand (2NK), logsumexp (3N), the test (5K)."""
    return iters * (2 * n * k + 4 * n + k) + candidates * (2 * n * k + 3 * n + 10 * k)


def reirl_work(n_iters, ladder_chunks, chunk: int) -> tuple[int, int]:
    """(iterations, candidates) that REIRL runs made, from their own diagnostics: ``n_iters`` per instance and
    ``ladder_chunks`` (the mean number of [chunk, K] x [K, N] products per iteration), so chunk x ladder_chunks x
    n_iters candidates were evaluated (all of a chunk, the one accepted and those after it)."""
    it = np.asarray(n_iters, np.float64)
    chunks = np.rint(np.asarray(ladder_chunks, np.float64) * it)  # the exact integer total, from a float32 mean
    return int(it.sum()), int(chunk * chunks.sum())


def reirl_bytes(n: int, k: int, instances: int) -> float:
    """F read once (shared by the vmapped instances), each f_hat read and theta written once (float32)."""
    return 4.0 * (n * k + 2 * instances * k)


def lscde_flops(n: int, b: int, dx: int, dy: int, n_sigma: int, n_folds: int, n_lambda: int) -> float:
    """LSCDE 5-fold CV over sigma x lambda and the refit, for n samples and b kernels (docs/design.md 3.1).

    Per (sigma, fold): the kernels k(x, u) [n, b] (3 dx + 2 each) and k(y, v) (3 dy + 2), k(v, v') [b, b]
    (3 dy + 2); H = kvv * (K_train^T K_train) (2 n_train b^2 + 2 b^2), h (2 n_train b); one symmetric
    tridiagonal reduction (4/3) b^3 serves every lambda (Householder reflectors applied to h and back per
    lambda, 4 b^2 each); per lambda the held-out score, two logsumexps over b per held-out sample (6 n_test b).
    The refit: the same kernels and H on all n samples and one Cholesky solve (b^3 / 3 + 2 b^2).
    """
    n_test = n / n_folds
    n_train = n - n_test
    kernels = n * b * (3 * dx + 2) + n * b * (3 * dy + 2) + b * b * (3 * dy + 2)
    per_fold = kernels + 2 * n_train * b * b + 2 * b * b + 2 * n_train * b + (4 / 3) * b**3
    per_fold += n_lambda * (4 * b * b + 6 * n_test * b)
    refit = kernels + 2 * n * b * b + 2 * b * b + 2 * n * b + b**3 / 3 + 2 * b * b
    return n_sigma * n_folds * per_fold + refit


def vi_flops(n_states: int, n_actions: int, sweeps: int) -> float:
    """Value iteration: per sweep and state, A gathered successor values, A - 1 comparisons, gamma * and R +."""
    return sweeps * n_states * (n_actions + 1)


def vi_bytes(n_states: int, n_actions: int, goals: int) -> float:
    """The int32 next-state table once, each reward read and each V written once (float32)."""
    return 4.0 * (n_states * n_actions + 2 * goals * n_states)


def grid_work(out: dict, chunk: int) -> dict:
    """What a grid batch's run made, from its outputs (``experiment.compile_batch``'s ``run()[0]``): REIRL
    iterations and line-search candidates (``reirl_work``) and value-iteration sweeps, summed over every instance
    (repetitions x sweep points x conditions x methods), and the number of instances."""
    iters, cand = reirl_work(out["reirl_iters"], out["reirl_ladder_chunks"], chunk)
    sweeps = np.asarray(out["vi_sweeps"])
    return {"reirl_iters": iters, "reirl_candidates": cand, "vi_sweeps": int(sweeps.sum()),
            "instances": int(np.asarray(out["reirl_iters"]).size)}


def grid_flops(s: config.Settings, n_reps: int, work: dict, n_conditions: int = 3) -> dict:
    """The grid experiment's floor, by component, for n_reps repetitions (docs/design.md 4.1; shapes from ``s``,
    the counts of the loops from ``work``, what the run made: ``grid_work``).

    Per repetition and sweep point: one LSCDE CV fit (``lscde_flops``); C x M REIRL instances (``reirl_flops`` with
    the iterations and candidates the run made); per instance the evaluation: value iteration on the agent grid for
    the sweeps it ran, R_hat = psi theta (2 S K), Q (2 S A), the greedy rollout of H steps from every state (S H) and
    pointer-doubling policy evaluation (12 doublings, ~3 S each); per condition the mappings of the M x H
    demonstration samples: eq. 7's weights over b kernels (3 dx + 4 each), the nearest agent state (S (3 dy + 1))
    for Proposed and LinearRegression, the kernel table [b, S] (3 dy + 2 each) and one [b] x [b, S] product per
    sample for Proposed (density), the discounted sum (2 K per sample and method); the sampled trajectories:
    N x H steps, and the demonstrations, of a categorical over A actions (~5 A flops a step).
    """
    d = s.domain
    methods = s.experiment.methods
    n_agent = int(np.prod(d.agent_shape))
    a_agent = 3 ** len(d.agent_shape)
    a_expert = 3 ** len(d.expert_shape)
    dx, dy = len(d.expert_shape), len(d.agent_shape)
    sweep = experiment.sweep_values(s)
    k = n_agent  # onehot features
    instances = n_conditions * len(methods)
    if work["instances"] != n_reps * len(sweep) * instances:
        raise ValueError(f"grid_flops: {work['instances']} REIRL instances in the run's outputs, expected "
                         f"{n_reps} x {len(sweep)} x {instances}")
    lc = s.lscde
    lscde_f = sum(lscde_flops(n, min(lc.n_kernels, n), dx, dy, len(lc.sigma_grid), lc.n_folds, len(lc.lambda_grid))
                  for n in sweep)
    evaluate = 2 * n_agent * k + 2 * n_agent * a_agent + n_agent * d.horizon + 12 * 3 * n_agent
    samples = d.n_demos * d.horizon
    mapping_f = 0.0
    for n in sweep:
        b = min(lc.n_kernels, n)
        per_condition = 0.0
        if "Proposed" in methods:
            per_condition += samples * (b * (3 * dx + 4) + n_agent * (3 * dy + 1) + 2 * k)
        if "Proposed (density)" in methods:
            per_condition += samples * (b * (3 * dx + 4) + 2 * b * n_agent + 2 * k) + b * n_agent * (3 * dy + 2)
        if "LinearRegression" in methods:
            per_condition += samples * (2 * dx * dy + n_agent * (3 * dy + 1) + 2 * k)
        mapping_f += n_conditions * per_condition
    sampling_f = 5 * d.horizon * (s.reirl.n_samples * a_agent + n_conditions * d.n_demos * (a_expert + 2 * a_agent))
    per_rep = {"lscde": lscde_f, "mapping": mapping_f, "sampling": sampling_f}
    out = {name: n_reps * v for name, v in per_rep.items()}
    out["reirl"] = reirl_flops(s.reirl.n_samples, k, work["reirl_iters"], work["reirl_candidates"])
    out["evaluate"] = vi_flops(n_agent, a_agent, work["vi_sweeps"]) + work["instances"] * evaluate
    return {name: out[name] for name in ("lscde", "reirl", "evaluate", "mapping", "sampling")}


def floor_seconds(flops: float, nbytes: float, rates: dict) -> float:
    return max(flops / rates["matmul_flops_per_s"], nbytes / rates["copy_bytes_per_s"])


def xla_flops(compiled) -> float | None:
    """XLA's own flop count of a compiled function (loop bodies counted once, LAPACK calls not at all)."""
    try:
        cost = compiled.cost_analysis()
        cost = cost[0] if isinstance(cost, list | tuple) else cost
        return float(cost.get("flops")) if cost and cost.get("flops") is not None else None
    except Exception:  # cost analysis is best effort and differs between jax versions
        return None


# ---------------------------------------------------------------------------------------------------------
# The machine


def machine_info() -> dict:
    cpu, cache, flags, cores = "unknown", None, "", set()
    try:
        with open("/proc/cpuinfo") as fh:
            phys = None
            for line in fh:
                key, _, value = line.partition(":")
                key, value = key.strip(), value.strip()
                if key == "model name":
                    cpu = value
                elif key == "cache size":
                    cache = value
                elif key == "flags":
                    flags = value
                elif key == "physical id":
                    phys = value
                elif key == "core id":
                    cores.add((phys, value))
    except OSError:
        pass
    simd = [f for f in ("avx512f", "avx2", "fma") if f in flags.split()]
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO_DIR, capture_output=True,
                                text=True, timeout=10).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO_DIR,
                                    capture_output=True, text=True, timeout=10).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "", None
    return {
        "cpu": cpu,
        "cpu_cache": cache,
        "simd": simd,
        "logical_cpus": os.cpu_count(),
        "physical_cores": len(cores) or None,
        "usable_cpus": affinity,
        "jax": jax.__version__,
        "jaxlib": metadata.version("jaxlib"),
        "devices": [str(d) for d in jax.devices()],
        "numpy": np.__version__,
        "python": platform.python_version(),
        "blas_threads": {k: os.environ.get(k) for k in _BLAS_VARS},
        "blas_pinned_before_numpy": not _NUMPY_FIRST,
        "persistent_cache_in_process": jax.config.jax_compilation_cache_dir,
        "loadavg_start": list(os.getloadavg()),
        "git_commit": commit,
        "git_dirty": dirty,
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
    }


def machine_rates(b: Bench) -> dict:
    """The machine's float32 matmul rate and copy bandwidth through jax (medians), for the floor rows."""
    n = b.plan.matmul_n
    x = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    y = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
    matmul = jax.jit(lambda a, c: a @ c).lower(x, y).compile()
    size = b.plan.copy_mib * 2**20 // 4
    z = jnp.ones((size,), jnp.float32)
    copy_fn = jax.jit(lambda a: a + 1.0).lower(z).compile()  # reads and writes every element once
    t = alternate({"matmul": lambda: matmul(x, y), "copy": lambda: copy_fn(z)}, max(b.plan.runs, 5))
    rates = {"matmul_flops_per_s": 2.0 * n**3 / med(t["matmul"]), "copy_bytes_per_s": 2.0 * 4 * size / med(t["copy"])}
    b.add("machine_matmul", med(t["matmul"]), runs=len(t["matmul"]), what=f"float32 matmul {n} x {n} through jax",
          note=f"{rates['matmul_flops_per_s'] / 1e9:.1f} GFLOP/s (2 n^3 flops)",
          gflops=rates["matmul_flops_per_s"] / 1e9)
    b.add("machine_copy", med(t["copy"]), runs=len(t["copy"]), what=f"x + 1 over {b.plan.copy_mib} MiB float32",
          note=f"{rates['copy_bytes_per_s'] / 1e9:.1f} GB/s (read + write)",
          gbytes_per_s=rates["copy_bytes_per_s"] / 1e9)
    return rates


# ---------------------------------------------------------------------------------------------------------
# Row 1: the grid experiment


def bench_grid(b: Bench) -> None:
    plan = b.plan
    s = grid_settings(plan)
    dom, build_s = _build(s)
    b.shared.update(grid_settings=s, grid_domain=dom)
    b.add("grid_build_s", build_s, runs=1, what="grid domain build (tables, optimal policies, loss table)",
          note="once; not part of any run time below")
    n_reps = plan.n_reps
    run_batch, compile_batch_s = compile_batch(dom, s, n_reps)
    one, compile_one_s = compile_one(dom, s)
    cache = ("persistent compilation cache: the cold CLI run's (a hit when the programs match)" if plan.share_cache
             else "persistent compilation cache off")
    b.add("grid_compile_vs_loop", compile_batch_s, "compile of jit(make_repetition) (one repetition)",
          compile_one_s, what=f"compile of the batch over {n_reps} repetitions",
          note=f"each compiled once in this process, {cache}", runs=1)

    # The loop over repetitions x conditions uses ONE jitted function of a one-goal domain for every goal.
    goals = tuple(tuple(g) for g in s.domain.goals)
    dyn = dynamic(s)
    keys = experiment.repetition_keys(s.experiment.seed, n_reps)
    loop_keys = [keys[r] for r in range(min(plan.loop_reps, n_reps))]
    last = {}

    def batch():
        last["out"] = run_batch()  # kept for jaxal's own line-search count (the floor row's note)
        return last["out"]

    fns = {"batch": batch}

    def loop():
        return [one(dom.params, dyn, k) for k in loop_keys]

    fns["loop"] = loop
    if plan.cond_loop:
        dom_goal = [_build(grid_settings(plan, **{"domain.goals": [list(g)]}))[0] for g in goals]
        s1 = grid_settings(plan, **{"domain.goals": [list(goals[0])]})
        one_goal, compile_goal_s = compile_one(dom_goal[0], s1)
        dyn1 = dynamic(s1)

        def cond_loop():
            return [one_goal(d.params, dyn1, k) for k in loop_keys for d in dom_goal]

        fns["cond_loop"] = cond_loop

    # (b) the float64 NumPy reference, sequential, on fewer repetitions.
    st = ref_settings(s)
    methods = s.experiment.methods

    def numpy_ref():
        grid_ref.run_table1(s.experiment.seed, plan.numpy_reps, st, methods, s.domain.n_paired)

    with count_reirl_candidates() as counts:
        numpy_ref()  # NumPy's warm-up (fills grid_ref's caches of optimal policies), counting REIRL's candidates
    cand = counts["candidates"] / max(counts["iterations"], 1)
    warm = tuple(fns)
    fns["numpy"] = numpy_ref
    t = alternate(fns, plan.runs, warmup=warm)
    batch_s = med(t["batch"])
    per_rep = batch_s / n_reps
    work = grid_work(last["out"][0], s.reirl.ladder_chunk)  # what the last timed run made
    b.shared.update(grid_batch_s=batch_s, grid_one=one, grid_batch_runs=t["batch"],
                    floor_grid=(s, n_reps, batch_s, cand, work))
    C, M = len(goals), len(s.experiment.methods)
    b.add("grid_batch_s", batch_s, runs=plan.runs,
          what=f"the grid experiment as ONE jitted batch: {C} conditions x {M} methods x {n_reps} repetitions",
          note=f"run only (compile {compile_batch_s:.1f} s apart); {M} methods (the paper's 3, and jaxal's "
               "Proposed (density) and LinearRegression)")
    sub = (f"seconds per repetition: the loop ran the same {n_reps} repetition keys as the batch"
           if plan.loop_reps >= n_reps else f"seconds per repetition: the loop ran {plan.loop_reps} of the {n_reps} "
           "repetition keys per run (a repetition's cost depends on its data, so a subset is a noisy estimate)")
    b.add("grid_batch_vs_loop", per_rep, "Python loop over repetitions of jit(make_repetition)",
          med(t["loop"]) / plan.loop_reps, runs=plan.runs,
          what="grid experiment per repetition: batch vs loop over repetitions (conditions and methods inside)",
          note=sub)
    if not plan.cond_loop:
        b.skip("grid_batch_vs_condloop", f"--{plan.name}")
    else:
        b.add("grid_batch_vs_condloop", per_rep, "Python loop over repetitions x conditions (one-goal jit)",
              med(t["cond_loop"]) / plan.loop_reps, runs=plan.runs,
              what=f"grid experiment per repetition: batch vs loop over repetitions and the {C} conditions",
              note=f"{sub}; one jitted one-goal function (compile {compile_goal_s:.1f} s) called with each goal's "
                   "params, so the LSCDE fit and REIRL samples are recomputed per condition, as a naive loop would")
    b.add("grid_batch_vs_numpy", per_rep, "tests/reference/grid_ref.py (float64 NumPy, sequential)",
          med(t["numpy"]) / plan.numpy_reps, runs=plan.runs,
          what="grid experiment per repetition: batch vs the NumPy reference",
          note=f"seconds per repetition ({C} conditions x {M} methods each): the batch ran {n_reps} repetitions, "
               f"NumPy {plan.numpy_reps} per run (single-threaded BLAS); its caches of optimal policies were "
               "filled by a warm-up run, as jaxal's build fills its tables")


def bench_progress(b: Bench) -> None:
    """The batch in its default chunks of repetitions (one call each, each logged when done) against one call over
    all the repetitions, and the repetitions looped (the default) against vmapped; the chunks change no number
    (tests/test_experiment.py)."""
    plan = b.plan
    s, dom = b.shared["grid_settings"], b.shared["grid_domain"]
    n_reps = plan.n_reps
    chunk = progress.chunk_size(n_reps)
    default, compile_loop = compile_batch(dom, s, n_reps)
    one_vmap, _ = compile_batch(dom, s, n_reps, max_batch=n_reps)
    vmapped, compile_vmap = compile_batch(dom, s, n_reps, repetitions="vmap")
    fns = {"default": default, "one vmap": one_vmap, "vmapped": vmapped}
    first = {k: _seconds(f) for k, f in fns.items()}
    t = alternate(fns, plan.runs, warmup=False)
    b.add("grid_loop_vs_vmap_reps", med(t["default"]), "the repetitions of each chunk vmapped "
          "(experiment.repetitions=vmap)", med(t["vmapped"]), runs=plan.runs,
          what=f"the grid batch of {n_reps} repetitions, each chunk's repetitions one after another (the default: "
               "a repetition's numbers depend on its key only)",
          note=f"run only; compile {compile_loop:.1f} s vs {compile_vmap:.1f} s")
    b.add("grid_chunks_vs_one_vmap", med(t["default"]), "all the repetitions in one call (silent)",
          med(t["one vmap"]), runs=plan.runs,
          what=f"the grid batch of {n_reps} repetitions in its default chunks of {chunk}, one call each, logging "
               "each chunk's progress",
          note=f"run only; first call {first['default']:.3f} s vs {first['one vmap']:.3f} s")


def bench_table3(b: Bench) -> None:
    plan = b.plan
    if plan.table3_sweep is None:
        b.skip("table3_batch_vs_loop", f"--{plan.name}")
        b.skip("table3_compile_vs_loop", f"--{plan.name}")
        return
    sweep = list(plan.table3_sweep)
    from omegaconf import OmegaConf

    table3 = OmegaConf.load(os.path.join(CONFIG_DIR, "experiment", "table3.yaml"))  # as `experiment=table3`
    s = grid_settings(plan, plan.table3_reps, **{"domain.goals": [[12, 12, 12]], "experiment.methods": ["Proposed"],
                                                 "experiment.sweep": {"n_paired": sweep},
                                                 "reirl.ladder_chunk": int(table3.reirl.ladder_chunk)})
    dom, _ = _build(s)
    run_batch, compile_s = compile_batch(dom, s, plan.table3_reps)
    points, compile_loop = [], 0.0
    for n in sweep:
        sn = dataclasses.replace(s, experiment=dataclasses.replace(
            s.experiment, sweep=dataclasses.replace(s.experiment.sweep, n_paired=(n,))))
        fn, c = compile_batch(dom, sn, plan.table3_reps)
        points.append(fn)
        compile_loop += c

    def loop():
        return [fn() for fn in points]

    t = alternate({"batch": run_batch, "loop": loop}, plan.runs)
    what = (f"Table III: goal (12,12,12), Proposed, n_paired {sweep} x {plan.table3_reps} repetitions as ONE batch "
            "(padded to 200 and masked)")
    b.add("table3_batch_vs_loop", med(t["batch"]), f"loop over the {len(sweep)} points, each its own batch",
          med(t["loop"]), runs=plan.runs, what=what, note="run only")
    b.add("table3_compile_vs_loop", compile_s, f"the {len(sweep)} per-point compiles", compile_loop, runs=1,
          what="Table III compile: one batch vs one compile per sweep point", note="each compiled once")


def bench_cold(b: Bench, cache: str | None = None) -> None:
    """``python -m jaxal domain=grid3d2d`` in a fresh process, start to exit, as a user waits for it.

    Its persistent compilation cache (``JAXAL_CACHE_DIR``) is ``cache`` (empty when given) or a temporary folder.
    """
    plan = b.plan
    overrides = _hydra_overrides(_grid_cfg(plan)) if plan.name == "tiny" else []
    if plan.name != "tiny" and plan.methods is not None:
        overrides = [f"experiment.methods={json.dumps(list(plan.methods))}"]
    env = {k: v for k, v in os.environ.items() if k not in _BLAS_VARS}
    env.update({k: v for k, v in _USER_ENV.items() if v is not None})
    env["JAX_PLATFORMS"] = "cpu"
    env["HYDRA_FULL_ERROR"] = "1"
    with tempfile.TemporaryDirectory(prefix="jaxal-bench-") as tmp:
        if cache is None:
            cache = os.path.join(tmp, "jax_cache")
        os.makedirs(cache, exist_ok=True)
        env["JAXAL_CACHE_DIR"] = cache
        results = []
        for i in range(plan.cold_runs):
            run_dir = os.path.join(tmp, f"run{i}")
            cmd = [sys.executable, "-m", "jaxal", "domain=grid3d2d", *overrides, f"hydra.run.dir={run_dir}"]
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, cwd=REPO_DIR, env=env, capture_output=True, text=True, timeout=1800)
            wall = time.perf_counter() - t0
            if proc.returncode != 0:
                raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}:\n{proc.stderr[-2000:]}")
            timing = {}
            with contextlib.suppress(OSError, ValueError):
                with open(os.path.join(run_dir, "results.json")) as fh:
                    timing = json.load(fh).get("timing", {})
            n_cache = sum(len(files) for _, _, files in os.walk(cache))
            results.append((wall, timing, n_cache))
    wall, timing, n_cache = results[0]
    cache_on = n_cache > 0
    parts = ", ".join(f"{k} {v:.1f} s" for k, v in timing.items() if isinstance(v, int | float))
    cmd_txt = "python -m jaxal domain=grid3d2d" + (" " + " ".join(overrides) if overrides else "")
    b.add("grid_cold_s", wall, runs=1, what=f"`{cmd_txt}` in a fresh process, start to exit (figures included)",
          note=f"persistent compilation cache {'on' if cache_on else 'off'} (JAXAL_CACHE_DIR=<empty temp dir>; "
               f"{n_cache} entries written); inside: {parts}", timing=timing, cache_entries=n_cache)
    if len(results) > 1:
        wall2, timing2, _ = results[1]
        parts2 = ", ".join(f"{k} {v:.1f} s" for k, v in timing2.items() if isinstance(v, int | float))
        b.add("grid_cold_cached_s", wall2, runs=1, what="the same command again, a fresh process",
              note=f"persistent cache from the first run {'(on)' if cache_on else '(off: nothing was written)'}; "
                   f"inside: {parts2}", timing=timing2)


# ---------------------------------------------------------------------------------------------------------
# Stopping rules: the converged defaults against the fixed counts, and make reproduce end to end

# The fixed-count algorithm: plain proximal gradient for all reirl.n_iters iterations, value iteration for all
# vi.n_sweeps sweeps (a tolerance only an exact fixed point meets).
FIXED_COUNTS = {"reirl.accelerate": False, "reirl.until_converged": False, "vi.tol": 1e-30}
FIXED_LAYOUT = "fold"  # REIRL's batch layout of the fixed counts (the defaults run each instance in its own loop)


def _counts(out: dict) -> dict:
    it, why = np.asarray(out["reirl_iters"]).ravel(), np.asarray(out["reirl_stop_reason"]).ravel()
    return {"reirl_iters_median": float(np.median(it)), "reirl_iters_max": int(it.max()),
            "reirl_stop_reasons": {n: int(np.sum(why == i)) for i, n in enumerate(reirl.STOP_REASONS)},
            "vi_sweeps_median": float(np.median(np.asarray(out["vi_sweeps"])))}


def _converged_vs_fixed(b: Bench, id_: str, s: config.Settings, build, n_reps: int, what: str) -> None:
    """The batch with the configured stopping rules against the fixed counts: compiled apart, timed alternately."""
    fixed = dataclasses.replace(s, reirl=dataclasses.replace(s.reirl, accelerate=False, until_converged=False,
                                                             batch_layout=FIXED_LAYOUT),
                                vi=dataclasses.replace(s.vi, tol=FIXED_COUNTS["vi.tol"]))
    dom, dom_fixed = build(s), build(fixed)  # a domain's evaluation reads vi.* when it is built
    jax.block_until_ready((dom.params, dom_fixed.params))
    run_new, compile_new = compile_batch(dom, s, n_reps)
    # The fixed counts as they ran before the stopping rules: every instance for all n_iters, so a repetition's
    # instances folded into one loop (one [B, K] x [K, N] product per step) waste nothing and that layout is theirs.
    run_fixed, compile_fixed = compile_batch(dom_fixed, fixed, n_reps)
    t = alternate({"new": run_new, "fixed": run_fixed}, max(1, b.plan.runs // 2))
    counts = _counts(run_new()[0])
    fixed_counts = _counts(run_fixed()[0])
    b.add(id_, med(t["new"]), f"the fixed counts: plain proximal gradient x {s.reirl.n_iters}, value iteration x "
          f"{s.vi.n_sweeps}, instances folded", med(t["fixed"]), runs=len(t["new"]), what=what,
          note=f"REIRL iterations median {counts['reirl_iters_median']:g} (max {counts['reirl_iters_max']}), stopped "
               f"by {counts['reirl_stop_reasons']}; value-iteration sweeps median {counts['vi_sweeps_median']:g} "
               f"(fixed: {fixed_counts['vi_sweeps_median']:g}); compile {compile_new:.1f} s vs {compile_fixed:.1f} s; "
               f"load average {os.getloadavg()[0]:.1f}",
          counts=counts, fixed_counts=fixed_counts, compile_s=compile_new, fixed_compile_s=compile_fixed)


def _linkarms_settings(plan: Plan) -> config.Settings:
    from omegaconf import OmegaConf

    arms = OmegaConf.to_container(OmegaConf.load(os.path.join(CONFIG_DIR, "domain", "linkarms.yaml")))
    # The five methods of the grid rows: the stopping rules change REIRL and value iteration, and the per-dimension
    # search (the same on both sides of the ratio) has its own rows (lscde20_per_dim).
    cfg = {"domain": arms["domain"], "reirl": arms.get("reirl", {}),
           "experiment": {"figures": False, "n_reps": plan.n_reps, "methods": list(GRID_METHODS)}}
    if plan.name == "tiny":
        cfg["reirl"].update(n_samples=100, n_iters=40)
        cfg["vi"] = {"n_sweeps": 100}
        cfg["experiment"]["methods"] = ["Random"]
    return config.load(cfg)


def _reproduce(b: Bench) -> None:
    """``python -m jaxal.reproduce`` end to end in fresh processes: cold (an empty compilation cache), then warm."""
    env = {k: v for k, v in os.environ.items() if k not in _BLAS_VARS}
    env.update({k: v for k, v in _USER_ENV.items() if v is not None})
    env["JAX_PLATFORMS"] = "cpu"
    quick = ["--quick"] if b.plan.name != "full" else []
    with tempfile.TemporaryDirectory(prefix="jaxal-bench-reproduce-") as tmp:
        env["JAXAL_CACHE_DIR"] = os.path.join(tmp, "jax_cache")
        os.makedirs(env["JAXAL_CACHE_DIR"])
        for id_, label in (("reproduce_cold_s", "an empty compilation cache"),
                           ("reproduce_warm_s", "the cache the cold run wrote")):
            cmd = [sys.executable, "-m", "jaxal.reproduce", *quick, "--out", os.path.join(tmp, "out")]
            load = os.getloadavg()[0]
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, cwd=REPO_DIR, env=env, capture_output=True, text=True, timeout=3600)
            wall = time.perf_counter() - t0
            if proc.returncode != 0:
                raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}:\n{proc.stderr[-2000:]}")
            b.add(id_, wall, runs=1, what=f"`python -m jaxal.reproduce{' --quick' if quick else ''}` (every part) in a "
                  f"fresh process with {label}", note=f"load average {load:.1f} at the start")


def bench_converged(b: Bench) -> None:
    """Rows ``grid_converged_vs_fixed``, ``linkarms_converged_vs_fixed``, ``reproduce_cold_s``, ``reproduce_warm_s``."""
    from jaxal.domains import linkarms

    plan = b.plan
    s = grid_settings(plan)
    _converged_vs_fixed(b, "grid_converged_vs_fixed", s, grid3d2d.build, plan.n_reps,
                        f"grid batch (3 goals x {len(s.experiment.methods)} methods x {plan.n_reps} repetitions) with "
                        "the stopping rules (FISTA + restart, reirl.tol / direction_tol, vi.tol)")
    if plan.name == "tiny":
        b.skip("linkarms_converged_vs_fixed", "--tiny")
        b.skip("reproduce_cold_s", "--tiny")
        b.skip("reproduce_warm_s", "--tiny")
        return
    sa = _linkarms_settings(plan)
    _converged_vs_fixed(b, "linkarms_converged_vs_fixed", sa, linkarms.build, plan.n_reps,
                        f"link-arms batch (2 conditions x {len(sa.experiment.methods)} methods x {plan.n_reps} "
                        "repetitions) with the stopping rules")
    _reproduce(b)


# ---------------------------------------------------------------------------------------------------------
# Row 2: value iteration


def _vi_sweeps_to_tolerance(next_state: np.ndarray, reward: np.ndarray, gamma: float, tol: float = 1e-6) -> int:
    V = np.zeros(next_state.shape[0])
    for sweep in range(1, 100_000):
        V_new = reward + gamma * V[next_state].max(axis=1)
        if np.max(np.abs(V_new - V)) < tol:
            return sweep
        V = V_new
    raise RuntimeError("value iteration did not reach the tolerance")


def bench_vi(b: Bench) -> None:
    import warnings

    import mdptoolbox.mdp
    import scipy.sparse as sp

    plan = b.plan
    gamma = 0.98
    shape = plan.vi_shape
    next_state, coords, _ = mdp.grid_next_state(shape)
    S, A = next_state.shape
    goal = int(np.ravel_multi_index(tuple(min(11, n - 1) for n in shape), shape))  # (12,12,12), 1-based
    r64 = np.zeros(S)
    r64[goal] = 1.0
    n_sweeps = _vi_sweeps_to_tolerance(next_state, r64, gamma)  # found once, then fixed for every side
    goals = np.linspace(0, S - 1, plan.vi_goals).astype(np.int64)
    R20 = np.zeros((len(goals), S), np.float32)
    R20[np.arange(len(goals)), goals] = 1.0
    r32 = r64.astype(np.float32)
    ns_j, r_j, R_j, g_j = jnp.asarray(next_state), jnp.asarray(r32), jnp.asarray(R20), jnp.float32(gamma)

    def vi(ns, r, g):  # tol 0: the sweeps stop early only at an exact float32 fixed point (counted for the floor)
        out = mdp.solve_values(ns, r, g, n_sweeps, 0.0)
        return out.values, out.residual, out.sweeps

    ours1 = jax.jit(vi).lower(ns_j, r_j, g_j).compile()
    ours20 = jax.jit(jax.vmap(vi, in_axes=(None, 0, None))).lower(ns_j, R_j, g_j).compile()

    def numpy_vi(R):  # vectorised NumPy, float32 as jaxal, the same fixed number of sweeps
        V = np.zeros_like(R)
        g = np.float32(gamma)
        for _ in range(n_sweeps):
            V = R + g * V[..., next_state].max(axis=-1)
        return V

    t = alternate({"ours1": lambda: ours1(ns_j, r_j, g_j), "np1": lambda: numpy_vi(r32),
                   "ours20": lambda: ours20(ns_j, R_j, g_j), "np20": lambda: numpy_vi(R20)}, plan.runs)
    what = f"value iteration on the {'x'.join(map(str, shape))} grid ({S} states x {A} actions, gamma {gamma}), " \
           f"{n_sweeps} sweeps (= first sweep with max|dV| < 1e-6 in float64, found once, then fixed)"
    swept = np.asarray(ours20(ns_j, R_j, g_j)[2])  # the sweeps each goal ran (its own count)
    ran = (f"; jaxal ran {swept.min()}-{swept.max()} sweeps (tol 0 stops only at an exact float32 fixed point), "
           f"NumPy all {n_sweeps}")
    b.add("vi1_vs_numpy", med(t["ours1"]), "vectorised NumPy (float32, same sweeps)", med(t["np1"]), runs=plan.runs,
          what=what + ", one goal", note=f"jit(mdp.solve_values), {int(ours1(ns_j, r_j, g_j)[2])} sweeps")
    b.add("vi20_vs_numpy", med(t["ours20"]), "vectorised NumPy over [goals, S] (float32)", med(t["np20"]),
          runs=plan.runs, what=what + f", {len(goals)} goals", note="jit(vmap(mdp.solve_values))" + ran)
    b.add("vi20_s", med(t["ours20"]), runs=plan.runs, what=what + f", {len(goals)} goals (vmap)")
    b.shared["vi"] = dict(S=S, A=A, n_sweeps=n_sweeps, goals=len(goals), seconds=med(t["ours20"]),
                          compiled=ours20, sweeps=int(swept.sum()), sweeps_min=int(swept.min()),
                          sweeps_max=int(swept.max()))

    # pymdptoolbox: sparse P[a] (S x S) and R[S, A]; its constructor is slow, so it is timed once.
    P = [sp.csr_matrix((np.ones(S), (np.arange(S), next_state[:, a])), shape=(S, S)) for a in range(A)]
    R = np.repeat(r64[:, None], A, axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its input check compares sparse matrices with 0 (SciPy warns)
        t0 = time.perf_counter()
        tb = mdptoolbox.mdp.ValueIteration(P, R, gamma, epsilon=0.01, max_iter=10 * n_sweeps)
        setup_s = time.perf_counter() - t0

        def tb_run():
            tb.V, tb.iter = np.zeros(S), 0
            tb.run()

        def tb_equal():
            V = np.zeros(S)
            for _ in range(n_sweeps):
                _, V = tb._bellmanOperator(V)
            return None

        t = alternate({"ours": lambda: ours1(ns_j, r_j, g_j), "tb": tb_run, "tb_eq": tb_equal}, plan.runs)
        V_tb_stop = np.asarray(tb.V)
        V_tb_eq = np.zeros(S)
        for _ in range(n_sweeps):
            _, V_tb_eq = tb._bellmanOperator(V_tb_eq)
    V_ours = np.asarray(ours1(ns_j, r_j, g_j)[0], np.float64)
    scale = float(np.max(np.abs(V_ours)))
    b.add("mdptoolbox_setup_s", setup_s, runs=1, what=f"pymdptoolbox ValueIteration constructor on {S} states",
          note="timed once (its input checks and iteration bound take this long every time)")
    b.add("vi1_vs_mdptoolbox", med(t["ours"]), "pymdptoolbox ValueIteration.run (its own stopping rule)",
          med(t["tb"]), runs=plan.runs, what=what + ", one goal",
          note=f"it stops after {tb.iter} sweeps on its span rule (ours runs {n_sweeps}): its V is the converged V "
               f"minus a constant, max|V_ours - V_tb| / max V = {np.max(np.abs(V_ours - V_tb_stop)) / scale:.2g}; "
               "run only, the setup is the row mdptoolbox_setup_s", toolbox_sweeps=int(tb.iter))
    b.add("vi1_vs_mdptoolbox_equal_sweeps", med(t["ours"]), f"pymdptoolbox's Bellman operator x {n_sweeps}",
          med(t["tb_eq"]), runs=plan.runs, what=what + ", one goal, equal sweeps",
          note=f"values at equal sweeps: max|V_ours(float32) - V_tb(float64)| / max V = "
               f"{np.max(np.abs(V_ours - V_tb_eq)) / scale:.2g}")


# ---------------------------------------------------------------------------------------------------------
# Row 3: LSCDE


def bench_lscde(b: Bench) -> None:
    plan = b.plan
    n = b_ = plan.lscde_n
    n_folds = 5
    s = lscde.LSCDEConfig()
    sigma_grid, lambda_grid = plan.lscde_grids or (s.sigma_grid, s.lambda_grid)
    rng = np.random.default_rng(0)
    coords = np.stack(np.unravel_index(np.arange(225), (15, 15)), axis=1) + 1.0
    X, Y, Cidx = [], [], []
    for _ in range(plan.lscde_reps):  # the grid's paired samples: y uniform on the agent states, x = (y, z)
        y = coords[rng.integers(225, size=n)]
        X.append(np.column_stack([y, rng.integers(1, 16, size=n)]).astype(np.float64))
        Y.append(y)
        Cidx.append(rng.choice(n, size=b_, replace=False))
    X, Y, Cidx = np.stack(X), np.stack(Y), np.stack(Cidx)
    fold_np = np.arange(n) % n_folds
    Xj, Yj, Cj = jnp.asarray(X, jnp.float32), jnp.asarray(Y, jnp.float32), jnp.asarray(Cidx, jnp.int32)
    sg, lg = jnp.asarray(sigma_grid, jnp.float32), jnp.asarray(lambda_grid, jnp.float32)
    w, kmask, folds = jnp.ones(n, jnp.float32), jnp.ones(b_, jnp.float32), jnp.asarray(fold_np, jnp.int32)
    hyper = lscde.LSCDEHyper(sg, lg, jnp.asarray(s.scale_grid, jnp.float32))
    static = lscde.LSCDEStatic(n_folds, fold_size=-(-n // n_folds), per_dim_passes=s.per_dim_passes)

    def fit(x, y, c):
        model, cv = lscde.cross_validate(lscde.LSCDEData(x, y, w, folds, c, kmask), hyper, static)
        return model.alpha, cv.sigma_index, cv.lambda_index

    ours1 = jax.jit(fit).lower(Xj[0], Yj[0], Cj[0]).compile()
    oursR = jax.jit(jax.vmap(fit)).lower(Xj, Yj, Cj).compile()

    def fit_per_dim(x, y, c):  # the shared CV, then the per-dimension search from its optimum (Proposed (per-dim))
        data = lscde.LSCDEData(x, y, w, folds, c, kmask)
        _, cv = lscde.cross_validate(data, hyper, static)
        model, pd = lscde.refine_per_dim(data, cv, hyper, static)
        return model.alpha, pd.scales

    pdR = jax.jit(jax.vmap(fit_per_dim)).lower(Xj, Yj, Cj).compile()

    def np_fit(r):
        return lscde_ref.fit_cv(X[r], Y[r], fold_np, Cidx[r], sigma_grid, lambda_grid, n_folds)

    def np_all():
        return [np_fit(r) for r in range(plan.lscde_reps)]

    t = alternate({"ours1": lambda: ours1(Xj[0], Yj[0], Cj[0]), "np1": lambda: (np_fit(0), None)[1],
                   "oursR": lambda: oursR(Xj, Yj, Cj), "npR": lambda: (np_all(), None)[1],
                   "pdR": lambda: pdR(Xj, Yj, Cj)}, plan.runs)
    _, si, li = oursR(Xj, Yj, Cj)
    ref = np_all()
    same = sum(int(np.isclose(sigma_grid[int(si[r])], m["sigma"]) and np.isclose(lambda_grid[int(li[r])], m["lam"]))
               for r, m in enumerate(ref))
    what = (f"LSCDE {n_folds}-fold CV over {len(sigma_grid)} sigmas x {len(lambda_grid)} lambdas and the refit, "
            f"{n} samples, {b_} kernels")
    algo = "NumPy solves (H + lambda I) alpha = h once per (sigma, fold, lambda): the same closed form"
    b.add("lscde1_vs_numpy", med(t["ours1"]), "tests/reference/lscde_ref.fit_cv (float64)", med(t["np1"]),
          runs=plan.runs, what=what + ", one repetition", note=f"jit(lscde.cross_validate); {algo}")
    b.add("lscde20_vs_numpy", med(t["oursR"]), f"lscde_ref.fit_cv in a loop x {plan.lscde_reps}", med(t["npR"]),
          runs=plan.runs, what=what + f", {plan.lscde_reps} repetitions (vmap)",
          note=f"same (sigma, lambda) chosen in {same}/{plan.lscde_reps}; {algo}")
    flops = plan.lscde_reps * lscde_flops(n, b_, 3, 2, len(sigma_grid), n_folds, len(lambda_grid))
    nbytes = 4.0 * plan.lscde_reps * (n * 5 + b_ + 2 * b_)  # samples and centres in, alpha and choices out
    b.shared["floor_lscde"] = (med(t["oursR"]), flops, nbytes, xla_flops(oursR), plan.lscde_reps)
    steps = s.per_dim_passes * 5 * len(s.scale_grid)  # candidate widths scored, as many (fold x lambda) fits each
    b.add("lscde20_per_dim", med(t["pdR"]), "lscde20 (the shared CV alone)", med(t["oursR"]),
          ratio=med(t["pdR"]) / med(t["oursR"]), runs=plan.runs,
          what=what + f", then the per-dimension search ({s.per_dim_passes} passes x 5 dimensions x "
                      f"{len(s.scale_grid)} scales), {plan.lscde_reps} repetitions (vmap)",
          note=f"ratio = per-dim / shared: the search scores {steps} candidate widths against the shared grid's "
               f"{len(sigma_grid)}, so {(steps + len(sigma_grid)) / len(sigma_grid):.1f}x the shared CV's work is "
               "its floor in units of the shared CV")
    pd_flops = plan.lscde_reps * lscde_flops(n, b_, 3, 2, len(sigma_grid) + steps, n_folds, len(lambda_grid))
    b.shared["floor_lscde_per_dim"] = (med(t["pdR"]), pd_flops, nbytes, xla_flops(pdR), plan.lscde_reps)


# ---------------------------------------------------------------------------------------------------------
# Row 4: REIRL


def _grid_reirl_instances(b: Bench) -> tuple[config.Settings, np.ndarray, np.ndarray]:
    """One grid repetition's REIRL instances from the float64 oracle (tests.reference.grid_ref): the settings, the
    sampled trajectories' features F [N, K] and the f_hat of every paper goal x REIRL method [G * M, K]. The REIRL
    and MCE rows time their solvers on these same instances."""
    s = b.shared.get("grid_settings") or grid_settings(b.plan)
    st = ref_settings(s)
    rng = np.random.default_rng(1)
    shared = grid_ref.prepare_repetition(rng, s.domain.n_paired, st)
    f_hats = []
    for goal in PAPER_GOALS:
        f, _ = grid_ref.feature_expectations(rng, goal, shared, st, REIRL_METHODS)
        f_hats += [f[m] for m in REIRL_METHODS]
    return s, shared["F"], np.stack(f_hats)


def bench_reirl(b: Bench) -> None:
    plan = b.plan
    s, F64, f64 = _grid_reirl_instances(b)
    N, K = F64.shape
    F32, f32 = jnp.asarray(F64, jnp.float32), jnp.asarray(f64, jnp.float32)
    eps, step = jnp.float32(s.reirl.epsilon), jnp.float32(s.reirl.step_size)
    T, bt, chunk = s.reirl.n_iters, s.reirl.max_backtracks, s.reirl.ladder_chunk

    def solve(f, F, e, t0):
        res = reirl.reirl(f, F, reirl.REIRLHyper(e, t0), reirl.REIRLStatic(T, bt, chunk))
        return res.theta, res.ladder_chunks, res.n_iters

    ours = jax.jit(jax.vmap(solve, in_axes=(0, None, None, None))).lower(f32, F32, eps, step).compile()

    def numpy_loop():
        return np.stack([reirl_ref.reirl(f, F64, s.reirl.epsilon, s.reirl.step_size, T, bt) for f in f64])

    with count_reirl_candidates() as counts:
        theta_np = numpy_loop()  # NumPy's warm-up, counting the line-search candidates
    cand = counts["candidates"] / max(counts["iterations"], 1)
    t = alternate({"ours": lambda: ours(f32, F32, eps, step), "numpy": lambda: (numpy_loop(), None)[1]}, plan.runs)
    theta, chunks, iters = ours(f32, F32, eps, step)
    iters_total, cand_total = reirl_work(iters, chunks, chunk)
    iters = np.asarray(iters)
    theta, chunks = np.asarray(theta, np.float64), float(np.mean(np.asarray(chunks)))
    ours_cand = (f"; jaxal ran {iters.tolist()} iterations (cap {T}) with {chunks:.2f} chunks of {chunk} candidates "
                 "per iteration")
    same_argmax = int(np.sum(np.argmax(theta, axis=1) == np.argmax(theta_np, axis=1)))
    rel = float(np.max(np.abs(theta - theta_np)) / max(np.max(np.abs(theta_np)), 1e-30))
    b.add("reirl_vs_numpy", med(t["ours"]), f"tests/reference/reirl_ref.reirl (float64) in a loop x {len(f64)}",
          med(t["numpy"]), runs=plan.runs,
          what=f"REIRL, {len(f64)} instances of one repetition (3 goals x {', '.join(REIRL_METHODS)}), F [{N}, {K}] "
               f"one-hot counts, {T} iterations (vmap over the instances)",
          note=f"NumPy (plain proximal gradient, {counts['iterations'] // max(counts['instances'], 1)} iterations "
               f"an instance) evaluated {cand:.2f} line-search candidates per iteration{ours_cand}; argmax theta "
               f"equal in {same_argmax}/{len(f64)}, max|dtheta| / max|theta| = {rel:.2g}", candidates_per_iter=cand,
          iters=iters.tolist())
    work = {"reirl_iters": iters_total, "reirl_candidates": cand_total, "instances": len(f64),
            "iters_min": int(iters.min()), "iters_max": int(iters.max()), "chunk": chunk}
    flops = reirl_flops(N, K, iters_total, cand_total)
    b.shared["floor_reirl"] = (med(t["ours"]), flops, reirl_bytes(N, K, len(f64)), xla_flops(ours), work)


# ---------------------------------------------------------------------------------------------------------
# MCE IRL (docs/design.md 3.7): per instance, against REIRL on the same instances, and against imitation's

IMITATION_PYTHON_ENV = "JAXAL_IMITATION_PYTHON"  # a Python with imitation 1.0.1 and torch (not a jaxal dependency)
PEER_ITERS = 100  # a fixed iteration count for both sides of mce_vs_imitation (no stopping rule on either)


def bench_mce(b: Bench) -> None:
    """Rows ``mce_instance`` and ``mce_batch_vs_reirl`` (the grid's 15 x 15 agent MDP)."""
    plan = b.plan
    s, F64, f64 = _grid_reirl_instances(b)
    f32, F32 = jnp.asarray(f64, jnp.float32), jnp.asarray(F64, jnp.float32)
    ns, _, _ = mdp.grid_next_state(tuple(s.domain.agent_shape))
    model = mce.deterministic_model(jnp.asarray(ns), None)
    H, gamma = s.domain.horizon, jnp.float32(s.reirl.gamma)
    hyper = mce.MCEHyper(jnp.float32(s.reirl.epsilon), jnp.float32(s.irl.mce_learning_rate))
    static = rules.static_part(s.irl, horizon=H)
    reirl_static = rules.static_part(s.reirl)
    reirl_hyper = reirl.REIRLHyper(jnp.float32(s.reirl.epsilon), jnp.float32(s.reirl.step_size))

    def one_mce(f):
        return mce.mce_irl(f, model, gamma, hyper, static)

    single = jax.jit(one_mce).lower(f32[0]).compile()
    batch = jax.jit(jax.vmap(one_mce)).lower(f32).compile()
    reirl_batch = jax.jit(jax.vmap(lambda f: reirl.reirl(f, F32, reirl_hyper, reirl_static))).lower(f32).compile()
    t = alternate({"one": lambda: single(f32[0]), "mce": lambda: batch(f32), "reirl": lambda: reirl_batch(f32)},
                  plan.runs)
    r1, rm, rr = single(f32[0]), batch(f32), reirl_batch(f32)
    it1 = int(r1.n_iters)
    b.add("mce_instance", med(t["one"]), runs=plan.runs,
          what=f"MCE IRL, one instance (Proposed, goal {PAPER_GOALS[0]}): {ns.shape[0]} states, {ns.shape[1]} actions, "
               f"H = {H}, until converged ({s.irl.mce_optimizer}, l1 eps = {s.reirl.epsilon:g})",
          note=f"{it1} iterations, {1e3 * med(t['one']) / max(it1, 1):.3g} ms per iteration",
          iters=it1)
    agree = int(np.sum(np.argmax(np.asarray(rm.theta), 1) == np.argmax(np.asarray(rr.theta), 1)))
    b.add("mce_batch_vs_reirl", med(t["mce"]), "REIRL (jaxal) on the same f_hat, vmapped", med(t["reirl"]),
          runs=plan.runs,
          what=f"the reward stage of one grid repetition: {len(f64)} instances (3 goals x "
               f"{', '.join(REIRL_METHODS)}), MCE against the model, REIRL against {F32.shape[0]} sampled "
               "trajectories; each until converged",
          note=f"MCE iterations {np.asarray(rm.n_iters).tolist()} (stopped by {_reasons(rm.stop_reason)}), REIRL "
               f"{np.asarray(rr.n_iters).tolist()} ({_reasons(rr.stop_reason)}); argmax R_hat equal in "
               f"{agree}/{len(f64)}", mce_iters=np.asarray(rm.n_iters).tolist(),
          reirl_iters=np.asarray(rr.n_iters).tolist())


def _reasons(stop_reason) -> dict:
    why = np.asarray(stop_reason).ravel()
    return {n: int(np.sum(why == i)) for i, n in enumerate(reirl.STOP_REASONS) if np.any(why == i)}


def bench_peers(b: Bench) -> None:
    """The rows against peer libraries (``make bench-peers`` builds their Python): ``mce_vs_imitation``."""
    s, _, f64 = _grid_reirl_instances(b)
    ns, _, _ = mdp.grid_next_state(tuple(s.domain.agent_shape))
    _mce_vs_imitation(b, ns, np.asarray(np.asarray(f64[3], np.float32), np.float64), s)


def _mce_vs_imitation(b: Bench, ns: np.ndarray, f_hat: np.ndarray, s: config.Settings) -> None:
    """imitation 1.0.1's MCEIRL and mce_occupancy_measures (tests/reference/imitation_peer.py, in the Python of
    ``JAXAL_IMITATION_PYTHON``) on the same MDP, one-hot features and demonstration occupancy."""
    peer = os.environ.get(IMITATION_PYTHON_ENV)
    what = (f"imitation 1.0.1 MCEIRL vs jaxal MCE IRL, {PEER_ITERS} SGD iterations each, grid {ns.shape[0]} states, "
            f"H = {s.domain.horizon}, gamma = {s.reirl.gamma:g}, the same demonstration occupancy (Optimal, goal "
            f"{PAPER_GOALS[1]})")
    if not peer:
        b.skip("mce_vs_imitation", f"{IMITATION_PYTHON_ENV} is not set (a Python with imitation and torch: "
                                   "`make bench-peers` builds one and runs this row)", what)
        return
    H, gamma, lr = s.domain.horizon, float(s.reirl.gamma), float(s.irl.mce_learning_rate)
    S, A = ns.shape
    T = np.zeros((S, A, S))
    T[np.arange(S)[:, None], np.arange(A)[None, :], ns] = 1.0
    d0 = np.full(S, 1.0 / S)
    theta_check = np.random.default_rng(2).normal(size=S)
    model = mce.deterministic_model(jnp.asarray(ns), None)
    with tempfile.TemporaryDirectory() as tmp:
        inp, out = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.json")
        # imitation's horizon h counts h + 1 states: h = H - 1 counts jaxal's H.
        np.savez(inp, transition=T, d0=d0, demo_om=f_hat, gamma=gamma, horizon=H - 1, n_iters=PEER_ITERS, lr=lr,
                 theta_check=theta_check)
        script = os.path.join(REPO_DIR, "tests", "reference", "imitation_peer.py")
        proc = subprocess.run([peer, script, inp, out], capture_output=True, text=True, timeout=1800)
        if proc.returncode != 0:
            b.skip("mce_vs_imitation", f"the peer failed: {proc.stderr.strip().splitlines()[-1:]}", what)
            return
        with open(out) as fh:
            got = json.load(fh)
    # Forward pass at one reward: sum_{t < H - 1} gamma^t D_t of imitation's horizon H - 1 (its D has H rows; the
    # last, reached by its uniform final action, is left out) against jaxal's over H - 1 states.
    D = np.asarray(got["D"])
    peer_vis = (gamma ** np.arange(H - 1)) @ D[: H - 1]
    _, log_pi = mce.soft_value_iteration(model, jnp.asarray(theta_check, jnp.float32), jnp.float32(gamma), H - 1)
    ours_vis = np.asarray(mce.visitation(model, log_pi, jnp.float32(gamma)), np.float64)
    fwd = float(np.max(np.abs(ours_vis - peer_vis)) / np.max(np.abs(peer_vis)))
    static = mce.MCEStatic(H, PEER_ITERS, 1e-30, "sgd", "none")
    hyper = mce.MCEHyper(jnp.float32(0.0), jnp.float32(lr))
    f32 = jnp.asarray(f_hat, jnp.float32)
    fn = jax.jit(lambda f: mce.mce_irl(f, model, jnp.float32(gamma), hyper, static)).lower(f32).compile()
    times = alternate({"ours": lambda: fn(f32)}, b.plan.runs)
    theta = np.asarray(fn(f32).theta, np.float64)
    peer_r = np.asarray(got["reward"])
    a, c = theta - theta.mean(), peer_r - peer_r.mean()
    corr = float(a @ c / np.sqrt((a @ a) * (c @ c)))
    rel = float(np.max(np.abs(a - c)) / np.max(np.abs(c)))
    b.add("mce_vs_imitation", med(times["ours"]), "imitation 1.0.1 mce_irl.MCEIRL (NumPy + torch, CPU)",
          got["train_s"], runs=b.plan.runs, what=what,
          note=f"forward pass (soft VI + occupancy, the aligned convention) max rel diff {fwd:.2g}; centred rewards "
               f"after {PEER_ITERS} iterations: correlation {corr:.4f}, max|diff| / max|R| = {rel:.2g}, argmax "
               f"{'equal' if np.argmax(theta) == np.argmax(peer_r) else 'different'} (imitation's training leaves "
               f"the discount out of its soft value iteration and takes its last action uniformly: not the same "
               f"objective); imitation {1e3 * got['train_s'] / PEER_ITERS:.3g} ms per iteration",
          forward_rel=fwd, reward_corr=corr, reward_rel=rel)


# ---------------------------------------------------------------------------------------------------------
# Row 5: scaling


def _scaled_goals(n: int, expert_shape: tuple) -> list:
    return [[max(1, round(g[0] * n / 15)), max(1, round(g[1] * n / 15)), max(1, round(g[2] * expert_shape[2] / 15))]
            for g in PAPER_GOALS]


def bench_scaling(b: Bench) -> dict:
    plan = b.plan
    s = b.shared.get("grid_settings") or grid_settings(plan)
    dom = b.shared.get("grid_domain") or _build(s)[0]
    M = len(s.experiment.methods)
    out = {"reps": [], "grids": []}
    budget = plan.budget_s

    def over_budget(id_: str, predicted: float, basis: str) -> bool:
        if budget <= 0 or predicted <= budget:
            return False
        b.skip(id_, f"one run predicted to take {predicted:.0f} s ({basis}) > the budget of {budget:.0f} s; "
                    "--budget 0 runs it")
        return True

    for n in plan.scaling_reps:
        note = ""
        if out["reps"] and not (n == plan.n_reps and "grid_batch_s" in b.shared):
            m, sec = out["reps"][-1]
            if over_budget(f"scale_reps_{n}", sec / m * n, f"scale_reps_{m}'s {sec / m:.3g} s per repetition x {n}"):
                continue
        if n == plan.n_reps and "grid_batch_s" in b.shared:
            seconds, runs, compile_s = b.shared["grid_batch_s"], len(b.shared["grid_batch_runs"]), None
            note = "the batch of grid_batch_s"
        elif n == 1:
            one = b.shared.get("grid_one") or compile_one(dom, s)[0]
            key, dyn = experiment.repetition_keys(s.experiment.seed, 1)[0], dynamic(s)
            t = alternate({"one": lambda one=one, key=key, dyn=dyn: one(dom.params, dyn, key)}, plan.runs)
            seconds, runs, compile_s = med(t["one"]), plan.runs, None
            note = "jit(make_repetition): one repetition, no vmap"
        else:
            big = n > 20
            max_batch = 80 if n > 80 else None
            fn, compile_s = compile_batch(dom, s, n, max_batch)
            t = alternate({"batch": fn}, plan.big_runs if big else plan.runs, warmup=not big)
            seconds, runs = med(t["batch"]), len(t["batch"])
            note = f"compile {compile_s:.1f} s" + (", no warm-up run (each run is long)" if big else "")
            if max_batch:
                note += f", experiment.max_batch={max_batch} (chunks of {max_batch})"
            del fn
        b.add(f"scale_reps_{n}", seconds, runs=runs, what=f"grid experiment (3 x {M} x {n} repetitions), run",
              note=f"{seconds / n:.3g} s per repetition; {note}", per_rep=seconds / n)
        out["reps"].append((n, seconds))
    for side, expert_shape, n_reps, runs in plan.scaling_grids:
        if side == 15 and tuple(expert_shape) == (15, 15, 15):
            match = [sec for n, sec in out["reps"] if n == n_reps]
            if match:
                seconds, runs_done, build_s = match[0], runs, None
                b.add(f"scale_grid_{side}x{side}", seconds, runs=runs_done,
                      what=f"grid experiment, agent {side}x{side}, expert {'x'.join(map(str, expert_shape))}, "
                           f"{n_reps} repetitions", note=f"= scale_reps_{n_reps}; {seconds / n_reps:.3g} s per "
                                                         "repetition", per_rep=seconds / n_reps, agent_states=side**2)
                out["grids"].append((side, seconds / n_reps))
                continue
        if out["grids"]:
            prev, per_prev = out["grids"][-1]
            predicted = per_prev * (side / prev) ** 4 * n_reps
            if over_budget(f"scale_grid_{side}x{side}", predicted,
                           f"{prev}x{prev}'s {per_prev:.3g} s per repetition x (states ratio)^2"):
                continue
        sg = grid_settings(plan, n_reps, **{"domain.agent_shape": [side, side],
                                             "domain.expert_shape": list(expert_shape),
                                             "domain.goals": _scaled_goals(side, expert_shape)})
        dom_g, build_s = _build(sg)
        fn, compile_s = compile_batch(dom_g, sg, n_reps)
        warm = runs > 1
        t = alternate({"batch": fn}, runs, warmup=warm)
        seconds = med(t["batch"])
        b.add(f"scale_grid_{side}x{side}", seconds, runs=runs,
              what=f"grid experiment, agent {side}x{side} ({side**2} states, one-hot K = {side**2}), expert "
                   f"{'x'.join(map(str, expert_shape))}, {n_reps} repetitions",
              note=f"{seconds / n_reps:.3g} s per repetition; build {build_s:.1f} s"
                   + f", compile {compile_s:.1f} s"
                   + ("" if warm else ", no warm-up run"), per_rep=seconds / n_reps, agent_states=side**2)
        out["grids"].append((side, seconds / n_reps))
        del fn, dom_g
    return out


def plot_scaling(data: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    if data["reps"]:
        n, sec = zip(*data["reps"], strict=True)
        ax = axes[0]
        ax.plot(n, sec, marker="o", label="run [s]")
        ax.plot(n, np.asarray(sec) / np.asarray(n), marker="s", label="per repetition [s]")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(n, [str(v) for v in n])
        ax.minorticks_off()
        ax.set_xlabel("repetitions in the batch")
        ax.set_ylabel("seconds")
        ax.set_title("grid experiment (15x15 agent), 3 conditions x 5 methods")
        ax.legend(fontsize=8)
    if data["grids"]:
        side, per = zip(*data["grids"], strict=True)
        ax = axes[1]
        states = np.asarray(side) ** 2
        ax.plot(states, per, marker="o")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(states, [f"{v}x{v}" for v in side])
        ax.minorticks_off()
        ax.set_xlabel("agent grid")
        ax.set_ylabel("seconds per repetition")
        ax.set_title("grid size")
    fig.tight_layout()
    report.save_figure(fig, path)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------------------
# Row 6: floors


def bench_floors(b: Bench, rates: dict) -> None:
    pending = b.shared.get("floor_grid")
    if pending is not None:
        s, n_reps, batch_s, cand, work = pending
        parts = grid_flops(s, n_reps, work)
        flops = sum(parts.values())
        nbytes = 4.0 * n_reps * 3 * len(s.experiment.methods) * int(np.prod(s.domain.agent_shape)) * 2  # theta out
        floor = floor_seconds(flops, nbytes, rates)
        share = ", ".join(f"{k} {v / flops:.0%}" for k, v in parts.items() if v > 0)
        n = work["instances"]
        b.add("floor_grid_batch", batch_s, FLOOR, floor, ratio=batch_s / floor, runs=len(b.shared["grid_batch_runs"]),
              what="grid batch (grid_batch_s) against its floor",
              note=f"{flops:.3g} flops ({share}; counted from what the run made: {n} REIRL instances, "
                   f"{work['reirl_iters'] / n:.1f} iterations and {work['reirl_candidates'] / n:.1f} line-search "
                   f"candidates each on average (chunks of {s.reirl.ladder_chunk}; NumPy needed {cand:.2f} per "
                   f"iteration), {work['vi_sweeps'] / n:.1f} value-iteration sweeps each), {nbytes:.3g} bytes; ratio "
                   "= achieved / floor", flops=flops, bytes=nbytes, flops_parts=parts, counted=work)
    elif "grid" in b.groups:
        b.skip("floor_grid_batch", "no grid row")
    for key, row, what, counted in (
        ("floor_lscde", "floor_lscde20", "LSCDE CV, {reps} repetitions (lscde20_vs_numpy)",
         "per (sigma, fold) one (4/3) b^3 tridiagonal reduction serving every lambda"),
        ("floor_lscde_per_dim", "floor_lscde20_per_dim",
         "LSCDE CV and the per-dimension search, {reps} repetitions (lscde20_per_dim)",
         "lscde_flops with every candidate width of the search as one more sigma"),
    ):
        if key not in b.shared:
            continue
        seconds, flops, nbytes, xla, reps = b.shared[key]
        floor = floor_seconds(flops, nbytes, rates)
        b.add(row, seconds, FLOOR, floor, ratio=seconds / floor, runs=b.plan.runs,
              what=what.format(reps=reps) + " against its floor",
              note=f"{flops:.3g} flops ({counted}), {nbytes:.3g} bytes; XLA counts {_fmt(xla)} flops, LAPACK calls "
                   "(eigh, Cholesky) not included; ratio = achieved / floor", flops=flops, bytes=nbytes, xla_flops=xla)
    if "floor_reirl" in b.shared:
        seconds, flops, nbytes, xla, work = b.shared["floor_reirl"]
        floor = floor_seconds(flops, nbytes, rates)
        n = work["instances"]
        b.add("floor_reirl", seconds, FLOOR, floor, ratio=seconds / floor, runs=b.plan.runs,
              what=f"REIRL, {n} instances (reirl_vs_numpy) against its floor",
              note=f"{flops:.3g} flops (counted from what the run made: {work['reirl_iters']} iterations in all "
                   f"({work['iters_min']}-{work['iters_max']} an instance) x 1 gradient, and "
                   f"{work['reirl_candidates']} line-search candidates evaluated ({work['chunk']} per product), "
                   f"2NK each), {nbytes:.3g} bytes; XLA counts {_fmt(xla)} flops (each loop body once); ratio = "
                   "achieved / floor", flops=flops, bytes=nbytes, xla_flops=xla, counted=work)
    if "vi" in b.shared:
        v = b.shared["vi"]
        flops = vi_flops(v["S"], v["A"], v["sweeps"])
        nbytes = vi_bytes(v["S"], v["A"], v["goals"])
        floor = floor_seconds(flops, nbytes, rates)
        b.add("floor_vi20", v["seconds"], FLOOR, floor, ratio=v["seconds"] / floor, runs=b.plan.runs,
              what=f"value iteration, {v['goals']} goals (vi20_s) against its floor",
              note=f"{flops:.3g} flops (counted from what the run made: {v['sweeps']} sweeps in all, "
                   f"{v['sweeps_min']}-{v['sweeps_max']} a goal, cap {v['n_sweeps']}), {nbytes:.3g} bytes (the "
                   "gathers cannot run at the matmul rate: this floor is far below what a gather-max can reach); "
                   "ratio = achieved / floor", flops=flops, bytes=nbytes,
              counted={"vi_sweeps": v["sweeps"], "goals": v["goals"], "cap": v["n_sweeps"]})


# ---------------------------------------------------------------------------------------------------------
# Output


def _fmt(x, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float | int):
        return f"{x:.{digits}g}"
    return str(x)


def markdown(machine: dict, rows: list[dict], plan: Plan, total_s: float) -> str:
    m = machine
    head = [
        f"# jaxal bench ({plan.name})",
        "",
        f"- machine: {m['cpu']} ({m['physical_cores']} cores, {m['logical_cpus']} logical, cache {m['cpu_cache']}, "
        f"{'/'.join(m['simd'])}); jax {m['jax']} (jaxlib {m['jaxlib']}), devices {', '.join(m['devices'])}",
        f"- numpy {m['numpy']}, python {m['python']}; NumPy BLAS threads "
        f"{m['blas_threads'].get('OPENBLAS_NUM_THREADS')} (pinned before NumPy: {m['blas_pinned_before_numpy']}); "
        f"git {m['git_commit']}{' (dirty)' if m['git_dirty'] else ''}; {m['date']}",
        f"- load average (1, 5, 15 min): start {', '.join(f'{v:.2f}' for v in m['loadavg_start'])}, end "
        f"{', '.join(f'{v:.2f}' for v in m['loadavg_end'])}; bench wall time {total_s:.0f} s",
        "- medians of `runs` timed runs after one warm-up call each, the two sides alternating; ratio = their "
        "seconds / ours (> 1: jaxal faster); floor_* rows: ratio = achieved / floor (>= 1)",
        "",
        "| id | seconds | vs | vs seconds | ratio | runs |",
        "|---|---|---|---|---|---|",
    ]
    body = [f"| {r['id']} | {_fmt(r['seconds'])} | {r['vs'] or ''} | {_fmt(r['vs_seconds'])} | {_fmt(r['ratio'])} "
            f"| {_fmt(r.get('runs'))} |" for r in rows]
    notes = ["", "Notes:", ""] + [f"- **{r['id']}**: " + ". ".join(x for x in (r["what"], r["note"]) if x)
                                  for r in rows]
    return "\n".join(head + body + notes) + "\n"


def run(plan: Plan, out_dir: str, groups: tuple = GROUPS) -> dict:
    t_start = time.perf_counter()
    machine = machine_info()
    b = Bench(plan)
    b.groups = groups
    _log(f"plan {plan.name}; groups {', '.join(groups)}; load average {machine['loadavg_start']}")
    cache_tmp = None
    order = GROUPS
    if plan.share_cache and "cold" in groups:
        # Tiny: the cold CLI run compiles first, and this process reuses its persistent compilation cache.
        cache_tmp = tempfile.TemporaryDirectory(prefix="jaxal-bench-cache-")
        jax.config.update("jax_compilation_cache_dir", cache_tmp.name)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        order = ("cold",) + tuple(g for g in GROUPS if g != "cold")
    rates = machine_rates(b)
    scaling = None
    for group in order:
        if group not in groups:
            continue
        t0 = time.perf_counter()
        _log(f"--- {group}")
        if group == "grid":
            bench_grid(b)
            bench_progress(b)
        elif group == "cold":
            bench_cold(b, cache_tmp.name if cache_tmp is not None else None)
        elif group == "table3":
            bench_table3(b)
        elif group == "vi":
            bench_vi(b)
        elif group == "lscde":
            bench_lscde(b)
        elif group == "reirl":
            bench_reirl(b)
        elif group == "mce":
            bench_mce(b)
        elif group == "peers":
            bench_peers(b)
        elif group == "scaling":
            scaling = bench_scaling(b)
        elif group == "converged":
            bench_converged(b)
        _log(f"--- {group} took {time.perf_counter() - t0:.1f} s; load average {os.getloadavg()[0]:.2f}")
    bench_floors(b, rates)
    if cache_tmp is not None:
        cache_tmp.cleanup()
    machine["loadavg_end"] = list(os.getloadavg())
    total_s = time.perf_counter() - t_start
    machine["bench_wall_s"] = total_s
    rows = b.rows
    result = {"machine": machine, "plan": dataclasses.asdict(plan), "rows": rows}
    os.makedirs(out_dir, exist_ok=True)
    report.write_json(os.path.join(out_dir, "latest.json"), result)
    md = markdown(machine, rows, plan, total_s)
    report.atomic_write(os.path.join(out_dir, "latest.md"), md)
    if scaling is not None:
        plot_scaling(scaling, os.path.join(out_dir, "scaling.png"))
    print(md, flush=True)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench", description=__doc__.splitlines()[0])
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="fewer repetitions and runs (a smoke check)")
    mode.add_argument("--tiny", action="store_true", help="tiny loops and counts (the test); numbers mean nothing")
    parser.add_argument("--out", default="bench", help="output folder (default bench/ under the current directory)")
    parser.add_argument("--only", default=None, help=f"comma-separated groups among {', '.join(GROUPS)}")
    parser.add_argument("--runs", type=int, default=None, help="timed runs per row (default: the plan's)")
    parser.add_argument("--budget", type=float, default=None,
                        help="skip a scaling point whose one run is predicted to take longer than this many seconds "
                             "(default 300; 0: run every point)")
    args = parser.parse_args(argv)
    plan = TINY if args.tiny else QUICK if args.quick else FULL
    if args.runs is not None:
        plan = dataclasses.replace(plan, runs=max(1, args.runs))
    if args.budget is not None:
        plan = dataclasses.replace(plan, budget_s=max(0.0, args.budget))
    groups = GROUPS
    if args.only:
        groups = tuple(g.strip() for g in args.only.split(",") if g.strip())
        unknown = [g for g in groups if g not in GROUPS]
        if unknown:
            parser.error(f"--only: unknown group(s) {', '.join(unknown)}; allowed: {', '.join(GROUPS)}")
    run(plan, args.out, groups)
    return 0


if __name__ == "__main__":
    sys.exit(main())
