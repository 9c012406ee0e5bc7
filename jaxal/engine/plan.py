"""What a batch runs: its method rows and sweep points, and where its repetitions go (keys, chunk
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
from jaxal.core import defaults
from jaxal.core.keys import repetition_keys
from jaxal.domains.base import Domain
from jaxal.engine import chunks, devices


def sweep_values(s: Settings) -> tuple[int, ...]:
    """Numbers of paired samples swept inside the batch (one value when there is no sweep)."""
    return tuple(s.experiment.sweep.n_paired) if s.experiment.sweep.n_paired else (s.domain.n_paired,)


def coupled(s: Settings) -> bool:
    """Whether a method of the run couples unpaired samples (``Proposed (OT)``): only then does the batch draw
    them and run the coupling, so every other program is the one it always was."""
    from jaxal.core import methods

    return methods.uses(s.experiment.methods, coupled=True)


def unpaired_values(s: Settings) -> tuple[int, ...]:
    """Numbers of unpaired samples per space swept inside the batch (``alignment.n_unpaired`` without a sweep)."""
    sweep = s.experiment.sweep.n_unpaired
    return tuple(sweep) if sweep else (s.alignment.n_unpaired,)


def sweep_points(s: Settings) -> tuple[tuple[int, int], ...]:
    """The batch's sweep points (n_paired, n_unpaired), n_unpaired outer: every swept number of paired samples
    with every swept number of unpaired ones (n_unpaired 0 where nothing couples), so a table's columns come in
    one group per number of unpaired samples."""
    unpaired = unpaired_values(s) if coupled(s) else (0,)
    return tuple((n, m) for m in unpaired for n in sweep_values(s))


def point_labels(s: Settings) -> tuple[int, ...]:
    """The n_paired of each sweep point (``sweep_points``): ``sweep_values`` itself unless n_unpaired is swept."""
    return tuple(n for n, _ in sweep_points(s))


def applicable(s: Settings) -> np.ndarray:
    """[M, S] bool over ``row_labels`` x ``sweep_points``: False where a method has nothing to learn its mapping
    from: fewer than 2 paired samples (a sweep of a run that couples may go down to 0, docs/alignment.md) and,
    for a coupled method, no unpaired samples either. The agent-space baselines need no pairs."""
    from jaxal.core import methods as method_table

    rows = []
    for m in row_methods(s):
        row = method_table.TABLE[m]
        rows.append([row.mapping is None or n >= 2 or (row.coupled and u > 0) for n, u in sweep_points(s)])
    return np.asarray(rows, bool)


def unpaired_swept(s: Settings) -> bool:
    """Whether the sweep points cross n_paired with several numbers of unpaired samples."""
    return coupled(s) and s.experiment.sweep.n_unpaired is not None


def check_coupling(domain: Domain, s: Settings) -> None:
    """A coupled method needs the domain's unpaired samples: a ConfigError for a domain without them."""
    if coupled(s) and domain.unpaired_samples is None:
        raise ConfigError("experiment.methods", list(s.experiment.methods),
                          f"methods without coupling: domain {domain.name} has no unpaired samples "
                          "(Domain.unpaired_samples) for Proposed (OT)")


def row_labels(s: Settings) -> tuple[str, ...]:
    """The names of the batch's method rows: every method of ``experiment.methods`` once per reward estimator of
    ``irl.solvers``, solver-major (REIRL's rows carry the method's own name, MCE's ``<method> [MCE]``)."""
    return tuple(m + defaults.SOLVER_SUFFIX[solver] for solver in s.irl.solvers for m in s.experiment.methods)


def row_methods(s: Settings) -> tuple[str, ...]:
    """The method of each row of ``row_labels`` (without the solver's suffix)."""
    return tuple(m for _ in s.irl.solvers for m in s.experiment.methods)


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
