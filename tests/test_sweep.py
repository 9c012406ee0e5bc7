"""Table III as one batch: padding and masking, nested samples, the sweep CLI, Hydra multirun configs, collect."""

from __future__ import annotations

import csv
import functools
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxal import collect, config
from jaxal.core import lscde, mapping
from jaxal.domains import grid3d2d
from jaxal.engine.batch import run_batch

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIGMAS = jnp.asarray([0.8, 1.2, 1.8, 2.7], jnp.float32)
LAMBDAS = jnp.asarray([1e-3, 1e-2, 1e-1, 0.5], jnp.float32)
N_FOLDS = 5

# A 5x5x5 -> 5x5 grid with short loops: the same code paths as the paper's settings, small shapes.
TINY = {
    "domain": {"name": "grid3d2d", "expert_shape": [5, 5, 5], "agent_shape": [5, 5], "goals": [[3, 3, 3]],
               "n_demos": 5, "horizon": 10},
    "lscde": {"n_kernels": 20},
    "reirl": {"n_samples": 100, "n_iters": 50},
    "vi": {"n_sweeps": 200},
    "experiment": {"name": "table3", "n_reps": 2, "methods": ["Proposed"], "figures": False},
}
TINY_ARGS = [
    "domain=grid3d2d", "experiment=table3", "domain.expert_shape=[5,5,5]", "domain.agent_shape=[5,5]",
    "domain.goals=[[3,3,3]]", "domain.n_demos=5", "domain.horizon=10", "lscde.n_kernels=20",
    "reirl.n_samples=100", "reirl.n_iters=50", "vi.n_sweeps=200", "experiment.n_reps=2",
]
GOAL = "(3,3,3)"  # the one goal of TINY_ARGS: the condition of every sweep row


@functools.partial(jax.jit, static_argnums=(5, 6, 7))
def _fit(x, y, weight, centre_idx, kernel_mask, standardize, mask_heldout, score):
    fold_ids = jnp.arange(x.shape[0]) % N_FOLDS
    static = lscde.LSCDEStatic(N_FOLDS, standardize=standardize, mask_heldout_centres=mask_heldout, score=score)
    data = lscde.LSCDEData(x, y, weight, fold_ids, centre_idx, kernel_mask)
    return mapping.fit_lscde_mapping(data, lscde.LSCDEHyper(SIGMAS, LAMBDAS), static)


@pytest.mark.parametrize(
    "standardize,mask_heldout,score",
    [(False, False, "nll"), (True, False, "nll"), (False, True, "nll"), (False, False, "squared")],
)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sweep__padded_masked_fit_equals_unpadded_fit(seed, standardize, mask_heldout, score):
    """n_c valid samples padded to n_max with weight 0, b kernels padded to n_kernels with masked centres: the
    same folds, CV scores, sigma, lambda, alpha and eq. 7 values as the fit on the n_c samples alone."""
    n_c, n_max, b, n_kernels, dx, dy = 23, 60, 15, 40, 3, 2
    kx, ky, kj, kc, kq = jax.random.split(jax.random.key(seed), 5)
    x = jax.random.normal(kx, (n_max, dx)) * jnp.asarray([1.0, 2.0, 0.5])
    y = x[:, :dy] + 0.7 * jax.random.normal(ky, (n_max, dy))
    # Padding that would change every number if it leaked in: far away, large and structured.
    junk = 50.0 + 10.0 * jax.random.normal(kj, (n_max - n_c, dx + dy))
    x = x.at[n_c:].set(junk[:, :dx])
    y = y.at[n_c:].set(junk[:, dx:])
    centres = jax.random.permutation(kc, n_c)[:b].astype(jnp.int32)

    ref = _fit(x[:n_c], y[:n_c], jnp.ones(n_c), centres, jnp.ones(b), standardize, mask_heldout, score)

    weight = (jnp.arange(n_max) < n_c).astype(jnp.float32)
    # Masked kernels point at padded samples (the worst case), placed between the real ones.
    idx = jnp.concatenate([centres[:7], jnp.arange(n_c, n_c + n_kernels - b), centres[7:]]).astype(jnp.int32)
    kmask = jnp.concatenate([jnp.ones(7), jnp.zeros(n_kernels - b), jnp.ones(b - 7)])
    pad = _fit(x, y, weight, idx, kmask, standardize, mask_heldout, score)

    real = np.asarray(kmask) > 0
    # float32 tolerance: at sigma 2.7 and lambda 1e-3, H + lambda I has a condition number near 1e4.
    np.testing.assert_allclose(np.asarray(pad.cv.scores), np.asarray(ref.cv.scores), rtol=1e-3, atol=1e-4)
    assert int(pad.cv.sigma_index) == int(ref.cv.sigma_index)
    assert int(pad.cv.lambda_index) == int(ref.cv.lambda_index)
    assert float(pad.model.sigma) == float(ref.model.sigma)
    assert float(pad.model.lam) == float(ref.model.lam)
    alpha_ref = np.asarray(ref.model.alpha)
    assert np.any(alpha_ref > 0)
    np.testing.assert_array_equal(np.asarray(pad.model.alpha)[~real], 0.0)
    np.testing.assert_allclose(np.asarray(pad.model.alpha)[real], alpha_ref, rtol=1e-4, atol=1e-5 * alpha_ref.max())

    # Eq. 7 (the conditional mean m(x) in original units) at demonstration-like queries and at the samples.
    queries = jnp.concatenate([x[:n_c], jax.random.normal(kq, (40, dx)) * 1.5])
    m_ref, fb_ref = jax.vmap(lambda q: mapping.lscde_conditional_mean(ref, q))(queries)
    m_pad, fb_pad = jax.vmap(lambda q: mapping.lscde_conditional_mean(pad, q))(queries)
    np.testing.assert_array_equal(np.asarray(fb_pad), np.asarray(fb_ref))
    np.testing.assert_allclose(np.asarray(m_pad), np.asarray(m_ref), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.mean(np.asarray(m_pad), 0), np.mean(np.asarray(m_ref), 0), rtol=1e-5, atol=1e-5)


def test_sweep__padded_cv_choice_on_grid_samples_equals_unpadded():
    """The paper's grid at n_c = 10 (padded to 200 samples and 100 kernels, as in Table III's batch): the same
    (sigma, lambda) as the unpadded fit, with the paper's sigma and lambda grids. Integer grid samples are far
    apart at n_c = 10, so a held-out score depends on tiny alphas: a solve with only normwise accuracy (one
    eigendecomposition per (sigma, fold)) picked another (sigma, lambda) in 5 of 20 such fits."""
    n_c, n_max, n_kernels = 10, 200, 100
    sigmas, lambdas = jnp.asarray(config.logspace(-1.5, 1.5, 9)), jnp.asarray(config.logspace(-3, 1, 9))
    fit = jax.jit(mapping.fit_lscde_mapping, static_argnums=(2,))
    hyper, static = lscde.LSCDEHyper(sigmas, lambdas), lscde.LSCDEStatic(N_FOLDS)
    choices = []
    for seed in range(20):
        k_y, k_z, k_c = jax.random.split(jax.random.key(seed), 3)
        y = jax.random.randint(k_y, (n_max, 2), 1, 16).astype(jnp.float32)
        x = jnp.concatenate([y, jax.random.randint(k_z, (n_max, 1), 1, 16).astype(jnp.float32)], axis=1)
        w = (jnp.arange(n_max) < n_c).astype(jnp.float32)
        ci, km = lscde.choose_centres(k_c, w, n_kernels)
        pad = fit(lscde.LSCDEData(x, y, w, jnp.arange(n_max) % N_FOLDS, ci, km), hyper, static)
        ci1, km1 = lscde.choose_centres(k_c, jnp.ones(n_c), n_c)
        one = fit(lscde.LSCDEData(x[:n_c], y[:n_c], jnp.ones(n_c), jnp.arange(n_c) % N_FOLDS, ci1, km1), hyper,
                  static)
        choices.append(((int(pad.cv.sigma_index), int(pad.cv.lambda_index)),
                        (int(one.cv.sigma_index), int(one.cv.lambda_index))))
    assert all(p == o for p, o in choices), [c for c in choices if c[0] != c[1]]


@pytest.mark.parametrize("n_c", [3, 10, 20, 45])
def test_sweep__centres_only_among_valid_samples(n_c):
    """b = min(n_kernels, n_c) distinct centres among the valid samples; the rest masked."""
    n_max, n_kernels = 50, 20
    weight = (jnp.arange(n_max) < n_c).astype(jnp.float32)
    idx, kmask = lscde.choose_centres(jax.random.key(n_c), weight, n_kernels)
    idx, kmask = np.asarray(idx), np.asarray(kmask)
    b = min(n_kernels, n_c)
    assert kmask.sum() == b
    real = idx[kmask > 0]
    assert len(set(real.tolist())) == b and np.all(real < n_c)
    assert np.all(idx < n_c)  # padded kernels point at a valid sample, masked


@pytest.fixture(scope="module")
def tiny_sweep():
    s = config.load({**TINY, "experiment": {**TINY["experiment"], "sweep": {"n_paired": [8, 20]}}})
    return s, grid3d2d.build(s)


def test_sweep__paired_samples_are_nested(tiny_sweep):
    """For a fixed repetition key, the n_c = 25 sample set contains the n_c = 10 set (it is a prefix), and a
    prefix does not depend on how many samples were drawn (JAX's partitionable threefry)."""
    _, dom = tiny_sweep
    key = jax.random.key(7)
    x200, y200 = dom.paired_samples(dom.params, key, 200)
    for n in (10, 25):
        x, y = dom.paired_samples(dom.params, key, n)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(x200[:n]))
        np.testing.assert_array_equal(np.asarray(y), np.asarray(y200[:n]))


def test_sweep__batch_point_equals_its_own_batch(tiny_sweep):
    """A padded sweep point inside the batch [8, 20] gives, repetition by repetition, the numbers of a batch of
    that point alone (same keys, nested samples, masked padding): the curve is paired, not noise."""
    s_sweep, dom = tiny_sweep
    s_one = config.load({**TINY, "experiment": {**TINY["experiment"], "sweep": {"n_paired": [8]}}})
    both = run_batch(dom, s_sweep, config.hypers(s_sweep))
    one = run_batch(dom, s_one, config.hypers(s_one))
    assert both.batch_shape == (1, 1, 2, 2) and one.batch_shape == (1, 1, 1, 2)
    for name in ("sigma", "lambda", "n_kernels"):
        np.testing.assert_allclose(both.fit[name][0], one.fit[name][0], rtol=1e-6, err_msg=name)
    np.testing.assert_array_equal(both.fit["n_kernels"], [[8, 8], [20, 20]])
    for name in ("policy_loss_1e-2", "terminal_x", "terminal_y", "lscde_fallbacks"):
        np.testing.assert_allclose(both.metrics[name][:, :, 0], one.metrics[name][:, :, 0], rtol=1e-4,
                                   atol=1e-4, err_msg=name)


def _cli(args, cwd=REPO, timeout=300):
    env = dict(os.environ, JAX_PLATFORMS="cpu", HYDRA_FULL_ERROR="0")
    return subprocess.run([sys.executable, "-m", "jaxal", *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


def _read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_sweep__cli_small_sweep_one_row_per_point(tmp_path):
    run_dir = tmp_path / "run"
    res = _cli([*TINY_ARGS, "experiment.sweep.n_paired=[6,12]", "experiment.figure_format=svg",
                f"hydra.run.dir={run_dir}"])
    assert res.returncode == 0, res.stderr[-3000:]
    rows = _read_csv(run_dir / "table3.csv")
    # experiment=table3 runs Proposed and Proposed (per-dim): one row per method and point
    assert [(r["method"], r["condition"]) for r in rows] == [
        ("Proposed", "6"), ("Proposed", "12"), ("Proposed (per-dim)", "6"), ("Proposed (per-dim)", "12")]
    # the swept variable in its own column, beside the combined label (which keeps its format)
    assert list(rows[0]) == ["method", "condition", "metric", "mean", "sd", "n", "condition_label", "n_paired"]
    assert [(r["condition_label"], r["n_paired"]) for r in rows] == [(GOAL, "6"), (GOAL, "12")] * 2
    assert {r["metric"] for r in rows} == {"policy_loss_1e-2"} and {r["n"] for r in rows} == {"2"}
    assert len(_read_csv(run_dir / "table3_classic.csv")) == 4
    results = json.loads((run_dir / "results.json").read_text())
    assert results["batch_shape"] == [1, 2, 2, 2]
    assert results["batch_axes"][2] == "sweep" and results["sweep"]["n_paired"] == [6, 12]
    assert results["timing"]["run_s"] > 0 and results["timing"]["compile_s"] > 0
    assert (run_dir / "table3.md").exists() and b"<svg" in (run_dir / "fig_table3.svg").read_bytes()
    # per_repetition.csv and load_run: every value at its goal, method, n_paired and repetition
    from jaxal import load_run

    run = load_run(run_dir)
    loss = run.metrics["policy_loss_1e-2"]
    assert loss.shape == (1, 2, 2, 2) and run.coords["sweep"] == [6, 12]
    per_rep = results["per_repetition"]
    tidy = [r for r in _read_csv(run_dir / "per_repetition.csv") if r["metric"] == "policy_loss_1e-2"]
    assert len(tidy) == 2 * 2 * 2
    for r in tidy:
        mi, si = results["methods"].index(r["method"]), [6, 12].index(int(r["n_paired"]))
        want = per_rep[r["n_paired"]][r["method"]]["policy_loss_1e-2"][int(r["repetition"])]
        assert r["condition"] == GOAL and float(r["value"]) == want == loss[0, mi, si, int(r["repetition"])]
    model = run.artifacts
    assert model["model_alpha"].shape[:2] == (2, 2) and model["model_u"].shape[:3] == model["model_alpha"].shape
    np.testing.assert_array_equal(model["model_sigma"], np.asarray(results["lscde"]["sigma"], np.float32))
    # fewer samples, fewer kernels: the first sweep point's padding kernels are masked out
    assert model["model_kernel_mask"][0].sum(axis=-1).tolist() == results["lscde"]["n_kernels"][0]
    assert "Table III" in res.stdout and "| 6 | 12 |" in res.stdout


@pytest.mark.parametrize("name,key,values", [("seeds", "experiment.seed", "0,1,2,3,4"),
                                             ("horizon", "domain.horizon", "25,50,100")])
def test_sweep__multirun_config_composes(name, key, values):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from jaxal import cli

    assert name in cli.register_sweeps()
    with initialize_config_dir(config_dir=cli.CONFIG_DIR, version_base="1.3"):
        cfg = compose("config", overrides=[f"+sweep={name}", "experiment=table3"], return_hydra_config=True)
        assert cfg.hydra.sweeper.params[key] == values
        plain = {k: OmegaConf.to_container(v, resolve=True) for k, v in cfg.items() if k != "hydra"}
        assert config.load(plain).experiment.name == "table3"  # the rest still validates
        both = compose("config", overrides=["+sweep=[seeds,horizon]"], return_hydra_config=True)
        assert set(both.hydra.sweeper.params) == {"experiment.seed", "domain.horizon"}


def test_sweep__unknown_sweep_is_one_line_error(tmp_path):
    res = _cli(["-m", "+sweep=nope", f"hydra.sweep.dir={tmp_path}"], timeout=60)
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and "horizon" in res.stderr and "seeds" in res.stderr


def test_sweep__multirun_jobs_and_collect(tmp_path):
    """A real multirun from another working directory: one run directory per job, gathered into one CSV."""
    sweep_dir = tmp_path / "multi"
    res = _cli(["-m", *TINY_ARGS, "experiment.sweep.n_paired=[6,12]", "experiment.seed=0,3", "experiment.figures=false",
                f"hydra.sweep.dir={sweep_dir}"], cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert sorted(p.name for p in sweep_dir.iterdir() if p.is_dir()) == ["0", "1"]
    assert collect.main([str(sweep_dir)]) == 0
    rows = _read_csv(sweep_dir / collect.DEFAULT_NAME)
    t3 = [r for r in rows if r["table"] == "table3" and r["method"] == "Proposed"]
    assert [(r["job"], r["experiment.seed"], r["condition"]) for r in t3] == [
        ("0", "0", "6"), ("0", "0", "12"), ("1", "3", "6"), ("1", "3", "12")]
    assert {r["method"] for r in rows} == {"Proposed", "Proposed (per-dim)"}
    assert len(rows) == 16  # table3 and table3_classic of two jobs, two methods each
    assert {(r["n_paired"], r["condition"]) for r in t3} == {("6", "6"), ("12", "12")}
    tidy = _read_csv(sweep_dir / "collected_per_repetition.csv")
    loss = [r for r in tidy if r["metric"] == "policy_loss_1e-2" and r["method"] == "Proposed"]
    assert [(r["job"], r["experiment.seed"], r["n_paired"], r["repetition"]) for r in loss] == [
        (job, seed, n, rep) for job, seed in (("0", "0"), ("1", "3")) for n in ("6", "12") for rep in ("0", "1")]
