"""The batch over every axis as one program, compiled once and run chunk by chunk (docs/design.md 2, "Batch
layout"), and its outputs in the results' layout.

The repetitions of a chunk run one after another (``map_repetitions``), so a repetition's outputs are bitwise a
function of its key and the settings, whatever the chunk holds (``experiment.repetitions=vmap`` vmaps them
instead: faster on a GPU, but float32 reductions vectorised over the repetitions then round a repetition's last
elements by its place in the chunk). With a mesh (``jaxal.engine.devices``) the keys are split over its devices
by ``jax.shard_map``. Outputs are shaped ``[n_conditions, n_methods, n_sweep, n_reps, ...]``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from jaxal import progress
from jaxal.config import Hypers, Settings
from jaxal.domains.base import LEARNED_OUTPUTS, Domain
from jaxal.engine import chunks
from jaxal.engine.devices import REPS_AXIS, compiler_options
from jaxal.engine.plan import Plan, make_plan, row_labels, sweep_points
from jaxal.engine.repetition import make_repetition

if TYPE_CHECKING:
    from jaxal.engine.ahead import CompileAhead

MODEL_PREFIX = "model_"  # fit entries that are the chosen LSCDE model (artifacts.npz), not diagnostics


class BatchResult(NamedTuple):
    """Host-side outputs of ``run_batch`` (NumPy arrays)."""

    metrics: dict  # name -> [C, M, n_sweep, n_reps] per-repetition metrics of the domain and of REIRL
    fit: dict  # name -> [n_sweep, n_reps] LSCDE diagnostics (sigma, lambda, edges)
    theta: np.ndarray  # [C, M, n_sweep, n_reps, K]
    batch_shape: tuple  # (C, M, n_sweep, n_reps)
    compile_s: float
    run_s: float
    n_devices: int = 1  # devices the repetition axis was split over (experiment.devices)
    sharding: str = "none"  # none | concurrent (shard_map) | serial (shards in turn; CPU, see engine.devices)
    # The learned arrays saved to artifacts.npz (never tabulated): ``Domain.evaluate``'s ``LEARNED_OUTPUTS``
    # [C, M, n_sweep, n_reps, ...] and the chosen LSCDE models, ``model_*`` [n_sweep, n_reps, ...]
    learned: dict | None = None


def map_repetitions(fn: Callable, keys: jax.Array):
    """``fn`` over the leading axis of ``keys``, one repetition after another, in a loop whose trip count XLA is not
    told, so that a chunk of one key runs the same compiled body as a chunk of many."""
    n = keys.shape[0]
    # XLA simplifies indexing into an axis of length 1, and with it the body; a second row that the loop never
    # writes keeps a chunk of one key on the same program.
    rows = max(n, 2)
    padded = keys[jnp.minimum(jnp.arange(rows), n - 1)]
    first = jax.eval_shape(fn, keys[0])
    outs = jax.tree.map(lambda a: jnp.zeros((rows,) + a.shape, a.dtype), first)
    n_dyn = jax.lax.optimization_barrier(jnp.asarray(n, jnp.int32))

    def body(i, outs):
        out = fn(padded[i])
        return jax.tree.map(lambda buf, o: jax.lax.dynamic_update_index_in_dim(buf, o, i, 0), outs, out)

    return jax.tree.map(lambda a: a[:n], jax.lax.fori_loop(0, n_dyn, body, outs))


def make_batch(domain: Domain, s: Settings, mesh: Mesh | None = None) -> jax.stages.Wrapped:
    """``jit(map_repetitions(one_repetition))`` (or ``jit(vmap(...))`` with ``experiment.repetitions=vmap``) over a
    chunk of repetition keys (``run_batch`` calls it once per chunk).

    With a ``mesh`` the keys' leading axis is split over its devices (``shard_map``); params and the traced
    values (``config.Hypers``) are replicated. The number of keys must then be a multiple of the mesh size
    (``make_plan`` pads).
    """
    one = make_repetition(domain, s)

    def batch(params, dyn, keys):
        if s.experiment.repetitions == "vmap":
            return jax.vmap(one, in_axes=(None, None, 0))(params, dyn, keys)
        return map_repetitions(lambda k: one(params, dyn, k), keys)

    if mesh is not None and mesh.size > 1:
        # check_vma=False: the kernels' loop carries start from constants (not "varying" over the mesh axis);
        # each device computes independent repetitions, so there is nothing to check.
        batch = jax.shard_map(batch, mesh=mesh, in_specs=(P(), P(), P(REPS_AXIS)), out_specs=P(REPS_AXIS),
                              check_vma=False)
    return jax.jit(batch, compiler_options=compiler_options())


def to_layout(a: np.ndarray) -> np.ndarray:
    """[R, n_sweep, C, M, ...] -> [C, M, n_sweep, R, ...]."""
    return np.transpose(a, (2, 3, 1, 0) + tuple(range(4, a.ndim)))


def placed(plan: Plan, params, dyn):
    """(params, dyn, place): the arguments placed for the plan's mesh, and how to place a chunk of keys."""
    dyn = jax.tree.map(jnp.asarray, dyn)
    if plan.mesh is None:
        return params, dyn, (lambda k: k)
    params, dyn = jax.device_put((params, dyn), NamedSharding(plan.mesh, P()))
    sharding = NamedSharding(plan.mesh, P(REPS_AXIS))
    return params, dyn, (lambda k: jax.device_put(k, sharding))


def compile_plan(domain: Domain, s: Settings, plan: Plan, params, dyn, place) -> Any:
    """The batch compiled for the plan's chunk shape (every chunk has it)."""
    batch = make_batch(domain, s, plan.mesh)
    compiled = chunks.compile_chunks(lambda k: batch.lower(params, dyn, place(k)), plan.keys, plan.chunking)
    return compiled[plan.chunking.size]


class CompiledBatch(NamedTuple):
    """A batch compiled for its chunk of repetitions (``compile_batch``)."""

    run: Callable[[], tuple]  # every chunk in turn, each logged: (metrics, fit, theta), [n_reps, ...] NumPy arrays
    compile_s: float  # this call's own compile time (with a program compiled ahead: the wait for it)
    n_devices: int
    mode: str  # devices.sharding_mode


def compile_batch(domain: Domain, s: Settings, dyn: Hypers, ahead: CompileAhead | None = None) -> CompiledBatch:
    """Compile the whole experiment once for a chunk of repetitions, or take the program ``ahead`` compiled for
    these settings (``jaxal.engine.ahead``); ``run()`` then calls it once per chunk (``chunks.run_chunks``) and
    may be called again (the bench times it)."""
    plan = make_plan(s)
    n_reps = s.experiment.n_reps
    t0 = time.perf_counter()
    compiled = ahead.take(s, dyn) if ahead is not None else None
    params, dyn, place = placed(plan, domain.params, dyn)
    try:
        if compiled is None:
            compiled = compile_plan(domain, s, plan, params, dyn, place)
    finally:
        if ahead is not None:
            ahead.release()
    compile_s = time.perf_counter() - t0

    def run():
        log = progress.Progress(int(plan.keys.shape[0]))
        _, out = chunks.run_chunks(lambda _, k: (None, compiled(params, dyn, place(k))), plan.keys, plan.chunking,
                                   after=lambda start, stop, _c, _o: log.add(stop - start))
        return jax.tree.map(lambda a: a[:n_reps], out)  # the devices' padding

    return CompiledBatch(run, compile_s, plan.n_devices, plan.mode)


def run_batch(domain: Domain, s: Settings, dyn: Hypers, ahead: CompileAhead | None = None) -> BatchResult:
    """``compile_batch``, then its run, with the outputs in the results' layout; compile and run times apart."""
    batch = compile_batch(domain, s, dyn, ahead)
    t1 = time.perf_counter()
    out, fit, theta = batch.run()
    t2 = time.perf_counter()
    out = {k: to_layout(v) for k, v in out.items()}
    fit = {k: np.swapaxes(v, 0, 1) for k, v in fit.items()}  # [R, n_sweep, ..] -> [n_sweep, R, ..]
    theta = to_layout(theta)
    learned = {k: fit.pop(k) for k in [k for k in fit if k.startswith(MODEL_PREFIX)]}
    learned.update({k: out.pop(k) for k in LEARNED_OUTPUTS if k in out})
    shape = (
        len(domain.condition_labels),
        len(row_labels(s)),
        len(sweep_points(s)),
        s.experiment.n_reps,
    )
    return BatchResult(out, fit, theta, shape, batch.compile_s, t2 - t1, batch.n_devices, batch.mode, learned)
