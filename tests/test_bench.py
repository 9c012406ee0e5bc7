"""``python -m benchmarks.bench --tiny`` runs every group end to end and writes the documented schema (no timing is
asserted: the numbers of a tiny run mean nothing, and the machine may be loaded)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

from benchmarks import cli, cost, harness, plans, problems
from benchmarks.groups import coupling
from tests.conftest import REPO


def test_bench__tiny_run_writes_the_schema(tmp_path):
    out = tmp_path / "bench"
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-m", "benchmarks.bench", "--tiny", "--out", str(out)], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads((out / "latest.json").read_text())
    assert set(data) >= {"machine", "rows"}
    for key in ("cpu", "logical_cpus", "jax", "devices", "loadavg_start", "loadavg_end"):
        assert key in data["machine"], key
    rows = {r["id"]: r for r in data["rows"]}
    assert len(rows) == len(data["rows"]), "row ids are unique"
    for row in data["rows"]:
        assert set(harness.ROW_KEYS) <= set(row), row
    for rid in harness.REQUIRED_IDS:
        assert rid in rows, rid
        assert rows[rid]["seconds"] is not None and math.isfinite(rows[rid]["seconds"]), rid
    for rid in ("grid_batch_vs_loop", "grid_batch_vs_numpy", "lscde20_vs_numpy", "reirl_vs_numpy"):
        r = rows[rid]
        assert r["vs"] and r["vs_seconds"] > 0
        assert math.isclose(r["ratio"], r["vs_seconds"] / r["seconds"], rel_tol=1e-9)
    for rid in ("grid_cold_s", "vi20_s"):
        assert rows[rid]["vs"] is None and rows[rid]["ratio"] is None
    floors = [r for r in data["rows"] if r["id"].startswith("floor_")]
    assert floors
    for r in floors:  # ratio = achieved / floor, and nothing runs faster than the machine's limit
        assert math.isclose(r["ratio"], r["seconds"] / r["vs_seconds"], rel_tol=1e-9)
        assert r["ratio"] >= 1, (r["id"], r["ratio"], r["note"])
    _assert_floors_count_the_run(rows)
    _assert_coupling_rows(rows)
    md = (out / "latest.md").read_text()
    assert "| id | seconds | vs | vs seconds | ratio | runs |" in md
    assert data["machine"]["cpu"] in md
    assert (out / "scaling.png").stat().st_size > 0


def _assert_floors_count_the_run(rows):
    """The floor rows count the iterations, candidates and sweeps the run made (its own diagnostics), not the caps:
    the tiny bench runs REIRL with its default cap, which its stopping rules end well before."""
    s = problems.grid_settings(plans.TINY)
    cap, n_samples, chunk = s.reirl.n_iters, s.reirl.n_samples, s.reirl.ladder_chunk
    n_features = int(math.prod(s.domain.agent_shape))  # one-hot
    ran = rows["reirl_vs_numpy"]["iters"]
    got = rows["floor_reirl"]["counted"]
    assert got["reirl_iters"] == sum(ran) < cap * len(ran), (got, ran)
    assert got["reirl_iters"] <= got["reirl_candidates"] <= chunk * (s.reirl.max_backtracks // chunk + 1) * sum(ran)
    flops = cost.reirl_flops(n_samples, n_features, got["reirl_iters"], got["reirl_candidates"])
    assert math.isclose(rows["floor_reirl"]["flops"], flops, rel_tol=1e-12)
    grid = rows["floor_grid_batch"]["counted"]
    assert grid["instances"] == plans.TINY.n_reps * len(s.domain.goals) * len(plans.TINY.methods)
    assert grid["instances"] <= grid["reirl_iters"] < cap * grid["instances"], grid
    assert grid["instances"] <= grid["vi_sweeps"] <= s.vi.n_sweeps * grid["instances"], grid
    assert math.isclose(rows["floor_grid_batch"]["flops_parts"]["reirl"],
                        cost.reirl_flops(n_samples, n_features, grid["reirl_iters"], grid["reirl_candidates"]),
                        rel_tol=1e-12)
    vi = rows["floor_vi20"]["counted"]
    assert vi["goals"] <= vi["vi_sweeps"] <= vi["goals"] * vi["cap"], vi


def _assert_coupling_rows(rows):
    """The coupling group's rows at each of the plan's unpaired counts: the coupled fit against Proposed's, its
    ratio the other way round (coupled / plain, as ``lscde20_per_dim``), and the coupling's outer iterations within
    the alignment section's bounds, the same in the coupled fit as in the coupling alone (the same inputs)."""
    plan = plans.TINY
    for m in plan.coupling_unpaired:
        a = coupling.coupling_settings(plan, m).alignment
        fit, alone = rows[f"coupled_fit_m{m}_vs_lscde"], rows[f"coupling_m{m}_s"]
        comp = rows[f"coupled_fit_m{m}_compile"]
        for r in (fit, comp):
            assert r["vs"] and r["seconds"] > 0 and r["vs_seconds"] > 0, r
            assert math.isclose(r["ratio"], r["seconds"] / r["vs_seconds"], rel_tol=1e-9), r
        assert alone["seconds"] > 0 and alone["vs"] is None and alone["ratio"] is None
        assert comp["coupling_compile_s"] > 0
        for r in (fit, alone):
            assert (r["n_paired"], r["n_unpaired"]) == (plan.coupling_paired, m)
            assert r["lscde_pairs"] == plan.coupling_paired + a.top_k * m
            assert a.min_iters <= r["coupling_iters"] <= a.n_iters, r
            assert isinstance(r["coupling_converged"], bool)
        assert (fit["coupling_iters"], fit["coupling_converged"]) == (alone["coupling_iters"],
                                                                     alone["coupling_converged"])


def test_bench__every_group_of_the_command_line_runs():
    """``--only`` accepts ``plans.GROUPS``; the run has a function for each (the cold run's takes the shared cache)."""
    assert set(cli.GROUP_RUNS) | {"cold"} == set(plans.GROUPS)
