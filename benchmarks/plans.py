"""What each mode of the bench runs (the full bench, ``--quick``, ``--tiny``: a ``Plan`` each) and the groups
of rows there are (``--only`` picks among ``GROUPS``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from jaxal import config

GROUPS = ("grid", "cold", "table3", "vi", "lscde", "coupling", "reirl", "mce", "peers", "scaling", "converged")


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
    coupling_paired: int  # paired samples (anchors) of the coupling group's fit
    coupling_unpaired: tuple  # unpaired samples per space, one fit each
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
    lscde_n=100, lscde_grids=None, lscde_reps=20, coupling_paired=10, coupling_unpaired=(200, 500),
    scaling_reps=(1, 5, 20, 80, 320),
    scaling_grids=((15, (15, 15, 15), 5, 5), (30, (30, 30, 30), 2, 3), (60, (60, 60, 15), 1, 1)), big_runs=1,
    cond_loop=True, share_cache=False, budget_s=300.0, matmul_n=2048, copy_mib=256,
)
QUICK = dataclasses.replace(
    FULL, name="quick", runs=2, n_reps=5, loop_reps=5, table3_sweep=(10, 100, 200), table3_reps=5, cold_runs=1,
    vi_goals=5, lscde_reps=5, coupling_unpaired=(50, 200), scaling_reps=(1, 5),
    scaling_grids=((15, (15, 15, 15), 5, 2), (30, (30, 30, 30), 2, 1)), matmul_n=1024, copy_mib=64,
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
    lscde_grids=((0.3, 1.0, 3.0), (0.01, 0.1, 1.0)), lscde_reps=3, coupling_paired=5,
    coupling_unpaired=(20,), scaling_reps=(1, 2),
    scaling_grids=((15, (15, 15, 15), 2, 2),), cond_loop=False, share_cache=True, budget_s=0.0, matmul_n=2048,
    copy_mib=8,
)
PLANS = {"full": FULL, "quick": QUICK, "tiny": TINY}
