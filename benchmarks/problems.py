"""The problems the groups time: the paper's grid settings as a plan sets them (through ``config.load``, as a
run loads them), the same problem in the float64 reference's terms (``reference.grid_ref``), the compiled batch and
single repetition, the built domain, and one repetition's REIRL instances, which the REIRL and MCE rows share."""

from __future__ import annotations

import copy
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.harness import Bench
from benchmarks.plans import Plan
from jaxal import config
from jaxal.core.keys import repetition_keys
from jaxal.domains import grid3d2d
from jaxal.engine import batch as engine_batch
from jaxal.engine.devices import compiler_options
from jaxal.engine.repetition import make_repetition
from reference import grid_ref

PAPER_GOALS = ((7, 7, 7), (12, 12, 3), (12, 12, 12))
REIRL_METHODS = ("Proposed", "Optimal", "Random")  # the paper's three methods: 3 goals x 3 = 9 REIRL instances


def grid_settings(plan: Plan, n_reps: int | None = None, **over) -> config.Settings:
    """The paper's grid settings (with the plan's sections) through ``config.load``; ``over``: 'section.key'."""
    cfg = grid_cfg(plan, n_reps)
    for key, value in over.items():
        section, name = key.split(".", 1)
        cfg.setdefault(section, {})[name] = value
    return config.load(cfg)


def grid_cfg(plan: Plan, n_reps: int | None = None) -> dict:
    cfg = copy.deepcopy(plan.grid)
    cfg.setdefault("domain", {})["name"] = "grid3d2d"
    exp = cfg.setdefault("experiment", {})
    exp.update(figures=False, n_reps=n_reps or plan.n_reps)
    if plan.methods is not None:
        exp["methods"] = list(plan.methods)
    return cfg


def hydra_overrides(cfg: dict) -> list[str]:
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
    (``engine.batch.compile_batch``): compiled once for a chunk of keys (``max_batch`` caps it, else
    ``engine.chunks.chunk_size``), called once per chunk, each chunk's outputs brought to the host and logged;
    ``repetitions`` sets ``experiment.repetitions`` (loop or vmap)."""
    exp = dataclasses.replace(s.experiment, n_reps=n_reps)
    if max_batch is not None:
        exp = dataclasses.replace(exp, max_batch=max_batch)
    if repetitions is not None:
        exp = dataclasses.replace(exp, repetitions=repetitions)
    s = dataclasses.replace(s, experiment=exp)
    batch = engine_batch.compile_batch(dom, s, config.hypers(s))
    return batch.run, batch.compile_s


def compile_one(dom, s: config.Settings):
    """(compiled jit(make_repetition), compile seconds): Algorithm 1 for one repetition key."""
    dyn = dynamic(s)
    key = repetition_keys(0, 1)[0]
    t0 = time.perf_counter()
    one = jax.jit(make_repetition(dom, s), compiler_options=compiler_options())
    compiled = one.lower(dom.params, dyn, key).compile()
    return compiled, time.perf_counter() - t0


def build_grid(s: config.Settings):
    t0 = time.perf_counter()
    dom = grid3d2d.build(s)
    jax.block_until_ready(dom.params)
    return dom, time.perf_counter() - t0


def grid_reirl_instances(b: Bench) -> tuple[config.Settings, np.ndarray, np.ndarray]:
    """One grid repetition's REIRL instances from the float64 oracle (reference.grid_ref): the settings, the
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
