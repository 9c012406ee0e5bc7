"""Determinism and precision through the real CLI (docs/reproduction.md "Determinism, precision, interruption").

Four tiny grid runs in three processes: seed 0 twice (bit-identical results.json metrics and tables), seed 1
(different numbers), and seed 0 in float64 (``experiment.x64=true``), which must agree with float32 on every
reported metric to the tolerances stated below, and give the same policy-loss table wherever the argmax states agree.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from tests.conftest import REPO, TINY_GRID, run_cli

EXACT = ("terminal_x", "terminal_y", "terminal_share", "constant_reward", "argmax_stable", "lscde_fallbacks",
         "reirl_nonfinite_steps")
# float32 vs float64, per-repetition metrics: (rtol, atol). The policy losses are table look-ups at the argmax state,
# computed once per precision; the classical loss follows a float32 value iteration; the REIRL diagnostics follow
# the line search, whose rounding slack is 16 epsilons of the run's dtype, so an iteration may accept another
# halving (the step then differs by a factor 2; the iterates stay close).
# How many iterations and sweeps were used, why REIRL stopped, and what depends on where it stopped (|theta| and the
# proximal-gradient norm of an unbounded dual, which stops on its direction): precision-dependent by design, as
# float32 reaches its rounding floor first (docs/convergence.md). The metrics computed from R_hat are compared.
STOPS = ("reirl_iters", "reirl_stop_reason", "vi_sweeps", "reirl_theta_norm", "reirl_grad_norm",
         "reirl_scale_defined")
TOLERANCE = {
    "policy_loss_1e-2": (1e-5, 1e-6),
    "policy_loss_classic": (1e-4, 1e-6),
    "reirl_ladder_chunks": (0.0, 0.25),
    "vi_residual": (1e-2, 1e-3),
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """a: seed 0; x64: seed 0 in float64; b and seed1: ONE multirun process (basic launcher) with jobs for seeds 0
    and 1, so the repeat also checks that a second job in a warm process reproduces a fresh process bit for bit."""
    root = tmp_path_factory.mktemp("determinism")

    def load(run_dir):
        with open(run_dir / "results.json") as fh:
            return json.load(fh), run_dir

    def single(name, extra):
        proc = run_cli(TINY_GRID + extra, root / name)
        assert proc.returncode == 0, (name, proc.stderr[-3000:])
        return {name: load(root / name)}

    def multirun():
        env = dict(os.environ, JAX_PLATFORMS="cpu", HYDRA_FULL_ERROR="0")
        cmd = [sys.executable, "-m", "jaxal", "-m", *TINY_GRID, "experiment.seed=0,1", f"hydra.sweep.dir={root}/m"]
        proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return {"b": load(root / "m" / "0"), "seed1": load(root / "m" / "1")}

    out = single("a", [])  # the first run fills the compilation cache the float32 repeats can use
    with ThreadPoolExecutor(max_workers=2) as pool:
        for part in pool.map(lambda f: f(), [lambda: single("x64", ["experiment.x64=true"]), multirun]):
            out.update(part)
    assert out["seed1"][0]["settings"]["experiment"]["seed"] == 1
    return out


def _metrics(res: dict) -> dict:
    return {k: res[k] for k in ("per_repetition", "lscde", "summary", "conditions", "methods", "batch_shape")}


def test_determinism__same_config_and_seed_give_bit_identical_results(runs):
    (a, dir_a), (b, dir_b) = runs["a"], runs["b"]
    assert _metrics(a) == _metrics(b)  # JSON floats are written with repr: equal text is equal bits
    for name in ("table1.csv", "table1_classic.csv", "table2.csv", "table1.md", "table2.md"):
        assert (dir_a / name).read_bytes() == (dir_b / name).read_bytes(), name


def test_determinism__different_seeds_differ(runs):
    a, s1 = runs["a"][0]["per_repetition"], runs["seed1"][0]["per_repetition"]
    differs = [(c, m, k) for c in a for m in a[c] for k in a[c][m] if a[c][m][k] != s1[c][m][k]]
    assert any(k == "reirl_theta_norm" for _, _, k in differs), differs
    assert runs["a"][0]["lscde"] != runs["seed1"][0]["lscde"] or len(differs) > 10


def test_determinism__float64_agrees_with_float32_on_every_reported_metric(runs):
    (f32, _), (f64, _) = runs["a"], runs["x64"]
    assert f64["environment"]["x64"] is True and f32["environment"]["x64"] is False
    seen = set()
    for c, per_method in f32["per_repetition"].items():
        for m, per_metric in per_method.items():
            for k, v32 in per_metric.items():
                a, b = np.asarray(v32, float), np.asarray(f64["per_repetition"][c][m][k], float)
                where = f"{c} {m} {k}"
                if k in STOPS:  # float32 stops where its rounding floor is reached, float64 later
                    assert np.all((a >= 0) & (b >= 0)), (where, a, b)
                elif k in EXACT:
                    np.testing.assert_array_equal(a, b, err_msg=where)
                elif k == "reirl_step":  # the same halving, or one more or less
                    assert np.all(np.isin(np.round(np.log2(a / b)), [-1, 0, 1])), (where, a, b)
                else:
                    rtol, atol = TOLERANCE[k]
                    np.testing.assert_allclose(b, a, rtol=rtol, atol=atol, err_msg=where)
                seen.add(k)
    assert seen >= set(EXACT) | set(TOLERANCE) | set(STOPS), seen  # every metric of the grid was compared
    for k, v32 in f32["lscde"].items():
        a, b = np.asarray(v32), np.asarray(f64["lscde"][k])
        # the same (sigma, lambda) and per-dimension widths chosen from the same grids (float32 grid values vs
        # float64 ones); the held-out scores behind the choices are continuous and follow float32 rounding
        rtol = 1e-4 if k.endswith("_score") else 1e-6
        np.testing.assert_allclose(b.astype(float), a.astype(float), rtol=rtol, err_msg=k)
    for k in ("lscde_fallbacks", "lscde_all_alpha_zero", "reirl_nonfinite_steps", "constant_rewards",
              "argmax_unstable", "sigma_at_edge", "lambda_at_edge"):
        assert f32["summary"][k] == f64["summary"][k], k


def _md_cells(path) -> dict:
    """{(row label, column index): cell} of a paper-layout Markdown table."""
    cells = {}
    for line in path.read_text().splitlines():
        if line.startswith("| ") and not line.startswith("| |"):
            parts = [p.strip() for p in line.strip("|").split("|")]
            for i, cell in enumerate(parts[1:]):
                cells[(parts[0], i)] = cell
    return cells


def test_determinism__policy_loss_tables_agree_where_the_argmax_states_agree(runs):
    """Where float32 and float64 pick the same argmax state in every repetition, the policy-loss table (Table I,
    the paper's precision) is the same, and its CSV means agree to 1e-5."""
    (f32, dir32), (f64, dir64) = runs["a"], runs["x64"]
    conditions = f32["conditions"]
    md32, md64 = _md_cells(dir32 / "table1.md"), _md_cells(dir64 / "table1.md")
    agree = 0
    for m in f32["methods"]:
        for ci, c in enumerate(conditions):
            same = all(f32["per_repetition"][c][m][k] == f64["per_repetition"][c][m][k]
                       for k in ("terminal_x", "terminal_y"))
            if not same:
                continue
            agree += 1
            for stat in ("mean", "sd"):
                assert md32[(f"{m} ({stat})", ci)] == md64[(f"{m} ({stat})", ci)], (m, c, stat)
    assert agree == len(f32["methods"]) * len(conditions)  # on this config the argmax states agree everywhere
    rows32 = (dir32 / "table1.csv").read_text().splitlines()[1:]
    rows64 = (dir64 / "table1.csv").read_text().splitlines()[1:]
    for r32, r64 in zip(rows32, rows64, strict=True):
        *key32, mean32, sd32, n32 = r32.rsplit(",", 3)
        *key64, mean64, sd64, n64 = r64.rsplit(",", 3)
        assert key32 == key64 and n32 == n64
        np.testing.assert_allclose(float(mean64), float(mean32), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(float(sd64), float(sd32), rtol=1e-4, atol=1e-5)
