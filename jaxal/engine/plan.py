"""What a batch runs: its method rows, sweep points and stage settings, and where its repetitions go (keys, chunk
size, devices, sharding mode, mesh).

A plan is a function of the settings and the devices JAX sees, never of the domain's arrays, so a batch compiled
ahead (``jaxal.engine.ahead``) for equal settings is the one a later run would compile.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import numpy as np
from jax.sharding import Mesh

from jaxal.config import ConfigError, Settings
from jaxal.core import defaults, lscde, mce, reirl
from jaxal.core.keys import repetition_keys
from jaxal.domains.base import Domain
from jaxal.engine import chunks, devices


def sweep_values(s: Settings) -> tuple[int, ...]:
    """Numbers of paired samples swept inside the batch (one value when there is no sweep)."""
    return tuple(s.experiment.sweep.n_paired) if s.experiment.sweep.n_paired else (s.domain.n_paired,)


def stage_settings(s: Settings, n_max: int) -> tuple[lscde.LSCDEStatic, reirl.REIRLStatic]:
    """The static settings of the LSCDE and REIRL stages for paired sample sets of at most ``n_max``."""
    lc, rc = s.lscde, s.reirl
    lscde_static = lscde.LSCDEStatic(
        n_folds=lc.n_folds,
        fold_size=-(-n_max // lc.n_folds),
        standardize=lc.standardize,
        mask_heldout_centres=lc.cv_mask_heldout_centres,
        score=lc.score,
        per_dim_passes=lc.per_dim_passes,
    )
    reirl_static = reirl.REIRLStatic(rc.n_iters, rc.max_backtracks, rc.ladder_chunk, rc.tol, rc.direction_tol,
                                     rc.window, rc.accelerate, rc.until_converged)
    return lscde_static, reirl_static


def row_labels(s: Settings) -> tuple[str, ...]:
    """The names of the batch's method rows: every method of ``experiment.methods`` once per reward estimator of
    ``irl.solvers``, solver-major (REIRL's rows carry the method's own name, MCE's ``<method> [MCE]``)."""
    return tuple(m + defaults.SOLVER_SUFFIX[solver] for solver in s.irl.solvers for m in s.experiment.methods)


def row_methods(s: Settings) -> tuple[str, ...]:
    """The method of each row of ``row_labels`` (without the solver's suffix)."""
    return tuple(m for _ in s.irl.solvers for m in s.experiment.methods)


def mce_settings(s: Settings, horizon: int) -> mce.MCEStatic:
    """The static settings of MCE IRL for trajectories of ``horizon`` states."""
    i = s.irl
    return mce.MCEStatic(horizon, i.mce_n_iters, i.mce_tol, i.mce_optimizer, i.mce_penalty, i.mce_direction_tol)


def check_solvers(domain: Domain, s: Settings) -> None:
    """MCE IRL needs the learner's tabular model: a ConfigError for a domain without one."""
    if "mce" in s.irl.solvers and domain.tabular_model is None:
        raise ConfigError("irl.solvers", list(s.irl.solvers),
                          f"reirl only: domain {domain.name} has no tabular model for MCE IRL (Domain.tabular_model)")


class Plan(NamedTuple):
    """Where a batch's repetitions run: the (padded) keys, their chunking, and the devices and mesh."""

    keys: jax.Array  # [n_reps padded to a multiple of n_devices] repetition keys
    chunking: chunks.Chunking  # equal chunks of ``size`` keys, one call of the compiled batch each
    n_devices: int
    mode: str  # devices.sharding_mode
    mesh: Mesh | None


def make_plan(s: Settings) -> Plan:
    """The plan of ``s``' batch on the devices JAX sees.

    On N > 1 devices n_reps is padded to a multiple of N with copies of the last key, whose outputs are dropped.
    With the repetitions looped (``map_repetitions``) no chunking changes a number (tests/test_experiment.py).
    """
    keys = repetition_keys(s.experiment.seed, s.experiment.n_reps)
    n_devices = devices.device_count(s)
    mode = devices.sharding_mode(n_devices)
    mesh = devices.make_mesh(n_devices) if mode == "concurrent" else None
    if n_devices > 1:
        n_padded = -(-keys.shape[0] // n_devices) * n_devices  # copies of the last key; their outputs are dropped
        keys = keys[np.minimum(np.arange(n_padded), keys.shape[0] - 1)]
    # With a mesh a chunk holds `size` repetitions per device; the serial shards all run on one device.
    n_split = n_devices if mesh is not None else 1
    size = chunks.chunk_size(keys.shape[0] // n_split, s.experiment.max_batch) * n_split
    return Plan(keys, chunks.Chunking(int(keys.shape[0]), size), n_devices, mode, mesh)
