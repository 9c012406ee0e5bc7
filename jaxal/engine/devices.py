"""The devices the repetition axis is split over, and the XLA options of the engine's compiled calls.

With ``experiment.devices`` = N > 1 (or ``auto``) the repetition axis is sharded over N devices: the keys are
placed with a ``NamedSharding`` over a one-axis mesh (``make_mesh``) and each device runs the same batch on its
share (``jax.shard_map``, so REIRL's line-search loop never waits on another device). Repetitions are independent
and keyed by index, so the results are those of one device.

CPU devices and jaxlib 0.10.2: its batched LAPACK kernels (the Cholesky of LSCDE's cross-validation) split a
batch over XLA's intra-op thread pool and block until the pieces finish; when N CPU devices run such a kernel at
once and N is at least the pool's size (the number of cores), every pool thread waits and the run deadlocks
(seen here: 2 devices on 2 cores hang in ``lapack_spotrf_ffi``). So on a CPU with fewer cores than N + 1 the N
shards run one after another on one device (``sharding_mode``; ``JAXAL_CPU_SHARDING=concurrent`` overrides).
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import jax
import numpy as np
from jax.sharding import Mesh

from jaxal.errors import ConfigError

if TYPE_CHECKING:
    from jaxal.config import Settings

REPS_AXIS = "reps"
CPU_OPT_LEVEL_ENV = "JAXAL_XLA_CPU_OPT_LEVEL"


def compiler_options() -> dict | None:
    """XLA options for the experiment's jitted calls: on CPU, LLVM optimisation level 1 (``JAXAL_XLA_CPU_OPT_LEVEL``;
    ``default`` keeps XLA's own).

    The run time is in matrix products (library calls) and small fusions, which level 1 compiles as fast code: the
    grid batch compiled in 6.5 s instead of 10.0 s and ran in 13.2 / 12.8 s against 13.1 / 14.3 s (2-core Xeon);
    level 0 doubled the run time. The persistent compilation cache keys on these options.
    """
    level = cpu_opt_level()
    if level is None or jax.default_backend() != "cpu":
        return None
    return {"xla_backend_optimization_level": level}


def cpu_opt_level() -> int | None:
    """``JAXAL_XLA_CPU_OPT_LEVEL`` (default 1; None for ``default``), checked without starting a JAX backend (the
    CLI checks it at start-up, before ``experiment.devices`` has set the number of CPU devices)."""
    level = os.environ.get(CPU_OPT_LEVEL_ENV, "1").strip()
    if level == "default":
        return None
    if level not in ("0", "1", "2", "3"):
        raise ConfigError(CPU_OPT_LEVEL_ENV, level, "0, 1, 2, 3 or default")
    return int(level)


def device_count(s: Settings) -> int:
    """How many devices the repetition axis is sharded over (``experiment.devices``: ``auto`` = all of them)."""
    available = jax.devices()
    want = s.experiment.devices
    n = len(available) if want == "auto" else int(want)
    if n > len(available):
        cpu = available[0].platform == "cpu"
        hint = " (on a CPU: XLA_FLAGS=--xla_force_host_platform_device_count=N)" if cpu else ""
        raise ConfigError("experiment.devices", want,
                          f"'auto' or at most the {len(available)} available {available[0].platform} device(s){hint}")
    return n


def request_cpu_devices(s: Settings) -> None:
    """``experiment.devices=N`` on a CPU: split the host into N JAX devices (``jax_num_cpu_devices``).

    Only possible before JAX starts its backends, and left alone when ``XLA_FLAGS`` already sets
    ``--xla_force_host_platform_device_count``; it does not change which platform JAX uses (a GPU stays the
    default), so a GPU run still needs N GPUs.
    """
    from jax._src import xla_bridge

    want = s.experiment.devices
    if not want.isdigit() or int(want) <= 1 or xla_bridge.backends_are_initialized():
        return
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return
    jax.config.update("jax_num_cpu_devices", int(want))


def usable_cores() -> int:
    """CPU cores this process may run on (the size of XLA's CPU intra-op thread pool)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def sharding_mode(n_devices: int) -> str:
    """How N devices share the repetitions: ``none`` (one device), ``concurrent`` (``shard_map`` over a mesh), or
    ``serial`` (N shards in turn on one device: CPU devices with fewer cores than N + 1, see the module doc)."""
    if n_devices <= 1:
        return "none"
    override = os.environ.get("JAXAL_CPU_SHARDING", "auto")
    if jax.devices()[0].platform != "cpu" or override == "concurrent":
        return "concurrent"
    if override == "serial" or usable_cores() < n_devices + 1:
        return "serial"
    return "concurrent"


def make_mesh(n_devices: int) -> Mesh:
    """A one-axis mesh (``REPS_AXIS``) over the first ``n_devices`` devices."""
    return Mesh(np.asarray(jax.devices()[:n_devices]), (REPS_AXIS,))
