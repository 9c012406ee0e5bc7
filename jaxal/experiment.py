"""Algorithm 1 for ONE repetition, and the batch over every axis as one program (docs/design.md 2, "Batch layout").

Per repetition, what does not depend on the goal or the method is computed once and shared: the paired
samples, the LSCDE fit and its cross-validation, the linear map, and REIRL's sampled trajectories with their
feature matrix. The condition and method axes are vmapped inside, so REIRL's matrix-vector products over the
shared feature matrix become matrix-matrix products; the sweep axis (number of paired samples, padded and
masked to one shape) is vmapped outside them. The repetitions of a chunk run one after another
(``map_repetitions``), so a repetition's outputs are bitwise a function of its key and the settings, whatever the
chunk holds (``experiment.repetitions=vmap`` vmaps them instead: faster on a GPU, but float32 reductions vectorised
over the repetitions then round a repetition's last elements by its place in the chunk). Outputs are shaped
``[n_conditions, n_methods, n_sweep, n_reps, ...]``.

With ``experiment.devices`` = N > 1 (or ``auto``) the repetition axis is sharded over N devices: the keys are
placed with a ``NamedSharding`` over a one-axis mesh and each device runs the same vmapped batch on its share
(``jax.shard_map``, so REIRL's line-search loop never waits on another device). Repetitions are independent and
keyed by index, so the results are those of one device; n_reps is padded to a multiple of N with copies of the
last key, whose outputs are dropped.

CPU devices and jaxlib 0.10.2: its batched LAPACK kernels (the Cholesky of LSCDE's cross-validation) split a
batch over XLA's intra-op thread pool and block until the pieces finish; when N CPU devices run such a kernel at
once and N is at least the pool's size (the number of cores), every pool thread waits and the run deadlocks
(seen here: 2 devices on 2 cores hang in ``lapack_spotrf_ffi``). So on a CPU with fewer cores than N + 1 the N
shards run one after another on one device (``sharding_mode``; ``JAXAL_CPU_SHARDING=concurrent`` overrides).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from jaxal import progress, rules
from jaxal.config import ConfigError, Hypers, Settings
from jaxal.core import defaults, features, lscde, pipeline
from jaxal.core import methods as method_table
from jaxal.core.keys import RepetitionKeys, repetition_keys, repetition_subkeys  # noqa: F401  (re-exported)
from jaxal.core.pipeline import mean_features
from jaxal.domains.base import LEARNED_OUTPUTS, Domain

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
    sharding: str = "none"  # none | concurrent (shard_map) | serial (shards in turn; CPU, see the module doc)
    # The learned arrays saved to artifacts.npz (never tabulated): ``Domain.evaluate``'s ``LEARNED_OUTPUTS``
    # [C, M, n_sweep, n_reps, ...] and the chosen LSCDE models, ``model_*`` [n_sweep, n_reps, ...]
    learned: dict | None = None


def sweep_values(s: Settings) -> tuple[int, ...]:
    """Numbers of paired samples swept inside the batch (one value when there is no sweep)."""
    return tuple(s.experiment.sweep.n_paired) if s.experiment.sweep.n_paired else (s.domain.n_paired,)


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


def make_repetition(domain: Domain, s: Settings) -> Callable[[Any, Hypers, jax.Array], dict]:
    """Algorithm 1 for one repetition over all conditions, methods and sweep points (no repetition axis): the
    stages of ``jaxal.core.pipeline``, vmapped over the conditions, methods and sweep points."""
    methods = s.experiment.methods
    feats = features.Features.of(domain.feature_kind, domain.feature_map)
    n_conditions = len(domain.condition_labels)
    sweep = sweep_values(s)
    n_max = max(sweep)
    n_kernels = min(s.lscde.n_kernels, n_max)
    lscde_static = rules.static_part(s.lscde, fold_size=lscde.fold_size(n_max, s.lscde.n_folds))
    reirl_static = rules.static_part(s.reirl)
    bandwidth, expectation = s.lscde.bandwidth, s.mapping.expectation
    # The per-dimension search runs where a method uses it.
    per_dim = bandwidth == "per_dim" or method_table.uses(methods, bandwidth="per_dim")
    check_solvers(domain, s)
    solvers = s.irl.solvers

    def one_repetition(params, dyn: Hypers, key: jax.Array) -> dict:
        k_pairs, k_centres, k_samples, k_demos, k_base = repetition_subkeys(key)
        x, y = domain.paired_samples(params, k_pairs, n_max)
        gamma = dyn.reirl.gamma
        F = domain.trajectory_features(params, domain.reirl_samples(params, k_samples), gamma)
        conditions = jnp.arange(n_conditions)
        k_opt, k_rand = jax.random.split(k_base)
        n_psi = features.n_features(feats.kind, feats.fmap, y.shape[-1])
        lscde_hyper, reirl_hyper = dyn.lscde, dyn.reirl

        def baseline(k, c, kind_):
            # Only for the baselines that are run (None otherwise), so a domain need not offer the others.
            if not method_table.uses(methods, baseline=kind_):
                return None
            obs = domain.agent_demos(params, k, c, kind_)
            return mean_features(domain.trajectory_features(params, obs, gamma), n_psi)

        def demos(c):
            # The same keys for every condition: the start states are paired across goals.
            x_demo = domain.expert_demos(params, k_demos, c)
            return x_demo, baseline(k_opt, c, "optimal"), baseline(k_rand, c, "random")

        x_demos, f_opt, f_rand = jax.vmap(demos)(conditions)

        def one_sweep_point(n_c):
            weight = (jnp.arange(n_max) < n_c).astype(x.dtype)
            centre_idx, kernel_mask = lscde.choose_centres(k_centres, weight, n_kernels)
            # Paired samples are i.i.d. (or shuffled by the domain), so folds by index are random folds,
            # and a prefix of the samples keeps its folds: the sweep's folds are nested like its samples.
            fold_ids = jnp.arange(n_max) % lscde_static.n_folds
            data = lscde.LSCDEData(x, y, weight, fold_ids, centre_idx, kernel_mask)
            maps = pipeline.fit_mappings(data, lscde_hyper, lscde_static, per_dim=per_dim)

            def method_features(x_demo, f_opt_c, f_rand_c):
                base = pipeline.Baselines(f_opt_c, f_rand_c)
                rows = [pipeline.method_feature_expectation(m, maps, feats, x_demo, gamma, base, expectation,
                                                            bandwidth) for m in methods]
                return jnp.stack([f for f, _ in rows]), jnp.stack([fb for _, fb in rows])

            f_hat, fallbacks = jax.vmap(method_features)(x_demos, f_opt, f_rand)  # [C, M, K], [C, M]

            # Each estimator on the same f_hat [C, M, K]; their rows are stacked along the method axis
            # (``row_labels``). With one estimator nothing is stacked: REIRL alone is the program it always was.
            results = [reward_stage(solver, f_hat) for solver in solvers]
            stack = (lambda xs: xs[0]) if len(results) == 1 else (lambda xs: jnp.concatenate(xs, axis=1))
            theta = stack([r.theta for r in results])
            theta_half = stack([r.theta_half for r in results])
            stage = jax.tree.map(lambda *xs: stack(list(xs)), *[pipeline.reward_diagnostics(r) for r in results])

            def evaluate(c, theta, theta_half):
                return domain.evaluate(params, c, theta, theta_half, gamma)

            per_method = jax.vmap(evaluate, in_axes=(None, 0, 0))
            out = jax.vmap(per_method)(conditions, theta, theta_half)
            out.update(lscde_fallbacks=stack([fallbacks] * len(solvers)), **stage)
            return out, pipeline.fit_diagnostics(maps, kernel_mask), theta

        def reward_stage(solver: str, f_hat):
            if solver == "reirl":
                def solve(f):
                    return pipeline.estimate_reward(f, F, reirl_hyper, reirl_static)
            else:
                model, horizon = domain.tabular_model(params)
                mce_hyper = dyn.irl._replace(epsilon=dyn.reirl.epsilon,
                                             learning_rate=jnp.asarray(dyn.irl.learning_rate, f_hat.dtype))
                mce_static = rules.static_part(s.irl, horizon=horizon)

                def solve(f):
                    return pipeline.estimate_reward_mce(f, model, gamma, mce_hyper, mce_static)
            # Conditions innermost: REIRL's batching rule folds that axis into one loop (a method's conditions
            # stop at similar iterations) and loops over the methods (reirl.batch_layout, docs/design.md 3.3).
            return jax.vmap(jax.vmap(solve), in_axes=1, out_axes=1)(f_hat)

        return jax.vmap(one_sweep_point)(jnp.asarray(sweep, jnp.int32))

    return one_repetition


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


def make_batch(domain: Domain, s: Settings, mesh: Mesh | None = None) -> Callable:
    """``jit(map_repetitions(one_repetition))`` (or ``jit(vmap(...))`` with ``experiment.repetitions=vmap``) over a
    chunk of repetition keys (``run_batch`` calls it once per chunk).

    With a ``mesh`` the keys' leading axis is split over its devices (``shard_map``); params and the traced
    values (``Hypers``) are replicated. The number of keys must then be a multiple of the mesh size (``run_batch``
    pads).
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


def _to_layout(a: np.ndarray) -> np.ndarray:
    """[R, n_sweep, C, M, ...] -> [C, M, n_sweep, R, ...]."""
    return np.transpose(a, (2, 3, 1, 0) + tuple(range(4, a.ndim)))


class _Plan(NamedTuple):
    """How ``compile_batch`` runs a batch: the (padded) keys, the chunk size and the placement of the arguments."""

    keys: np.ndarray
    size: int
    n_devices: int
    mode: str
    mesh: Mesh | None


def _plan(s: Settings) -> _Plan:
    keys = repetition_keys(s.experiment.seed, s.experiment.n_reps)
    n_devices = device_count(s)
    mode = sharding_mode(n_devices)
    mesh = make_mesh(n_devices) if mode == "concurrent" else None
    if n_devices > 1:
        n_padded = -(-keys.shape[0] // n_devices) * n_devices  # copies of the last key; their outputs are dropped
        keys = keys[np.minimum(np.arange(n_padded), keys.shape[0] - 1)]
    # Equal chunks of repetitions, one call of the compiled batch each, logged as each one finishes
    # (progress.run_in_chunks). With the repetitions looped (map_repetitions) no chunking changes a number
    # (tests/test_experiment.py).
    # With a mesh a chunk holds `size` repetitions per device; the serial shards all run on one device.
    n_split = n_devices if mesh is not None else 1
    size = progress.chunk_size(keys.shape[0] // n_split, s.experiment.max_batch) * n_split
    return _Plan(keys, size, n_devices, mode, mesh)


def _placed(plan: _Plan, params, dyn):
    """(params, dyn, place): the arguments placed for the plan's mesh, and how to place a chunk of keys."""
    dyn = jax.tree.map(jnp.asarray, dyn)
    if plan.mesh is None:
        return params, dyn, (lambda k: k)
    params, dyn = jax.device_put((params, dyn), NamedSharding(plan.mesh, P()))
    sharding = NamedSharding(plan.mesh, P(REPS_AXIS))
    return params, dyn, (lambda k: jax.device_put(k, sharding))


def _compile(domain: Domain, s: Settings, plan: _Plan, params, dyn, place):
    # The first chunk: the shape of every chunk.
    return make_batch(domain, s, plan.mesh).lower(params, dyn, place(plan.keys[:plan.size])).compile()


# Batches compiled ahead of their run (``compile_ahead``), by (settings, shapes and dtypes of the traced values).
_AHEAD: dict = {}
_AHEAD_LOCK = threading.Lock()
# Set once the batch running in the foreground is compiled (``run_batch``) or has given up (``release_ahead``):
# a compile ahead waits for it, so the two compiles do not share the cores.
_FOREGROUND_COMPILED = threading.Event()


def compile_ahead(build: Callable[[], Domain], s: Settings, dyn: Hypers) -> None:
    """Build the domain (``build()``) and compile the batch ``run_batch`` will run for ``s``, in a background
    thread, for a later call.

    ``make reproduce`` compiles the next part while the current one runs (XLA compiles on one core; the run leaves
    the other partly idle). The compiled program depends on the settings and the shapes only (the domain's arrays
    are its arguments), so a later ``compile_batch`` (``run_batch``) with equal settings, and a domain built from
    them, uses it, waiting for it if it is not ready; a failure here is left for that call to meet and report.
    JAX's backends must be started (and ``experiment.devices`` set) before this is called.
    """
    key = (s, _dyn_signature(dyn))
    done = threading.Event()
    entry = {"done": done, "compiled": None}
    _FOREGROUND_COMPILED.clear()

    def work():
        try:
            _FOREGROUND_COMPILED.wait()
            domain = build()
            plan = _plan(s)
            entry["compiled"] = _compile(domain, s, plan, *_placed(plan, domain.params, dyn))
        except Exception:  # noqa: BLE001 - run_batch compiles again and reports the error itself
            entry["compiled"] = None
        finally:
            done.set()

    # Not a daemon: the interpreter must not exit while XLA compiles (that aborts the process); ``finish_ahead``
    # waits for it.
    entry["thread"] = threading.Thread(target=work, name="jaxal-compile-ahead")
    with _AHEAD_LOCK:
        _AHEAD[key] = entry
    entry["thread"].start()


def finish_ahead() -> None:
    """Release and wait for every pending ``compile_ahead``, and drop what no run took."""
    release_ahead()
    with _AHEAD_LOCK:
        entries = list(_AHEAD.values())
        _AHEAD.clear()
    for entry in entries:
        entry["thread"].join()


def release_ahead() -> None:
    """Let a pending ``compile_ahead`` start: the foreground batch is compiled, or will not be (its run failed
    before). ``compile_batch`` calls it after its compile."""
    _FOREGROUND_COMPILED.set()


def _dyn_signature(dyn: Hypers) -> tuple:
    return tuple((np.shape(v), np.result_type(v).str) for v in jax.tree.leaves(dyn))


def _take_ahead(s: Settings, dyn: Hypers):
    with _AHEAD_LOCK:
        entry = _AHEAD.pop((s, _dyn_signature(dyn)), None)
    if entry is None:
        return None
    entry["done"].wait()
    return entry["compiled"]


class CompiledBatch(NamedTuple):
    """A batch compiled for its chunk of repetitions (``compile_batch``)."""

    run: Callable[[], tuple]  # every chunk in turn, each logged: (metrics, fit, theta), [n_reps, ...] NumPy arrays
    compile_s: float  # this call's own compile time (with a program compiled ahead: the wait for it)
    n_devices: int
    mode: str  # sharding_mode


def compile_batch(domain: Domain, s: Settings, dyn: Hypers) -> CompiledBatch:
    """Compile the whole experiment once for a chunk of repetitions, or take the program ``compile_ahead``
    compiled for these settings; ``run()`` then calls it once per chunk (``progress.run_in_chunks``) and may be
    called again (the bench times it)."""
    plan = _plan(s)
    n_reps = s.experiment.n_reps
    t0 = time.perf_counter()
    compiled = _take_ahead(s, dyn)
    params, dyn, place = _placed(plan, domain.params, dyn)
    try:
        if compiled is None:
            compiled = _compile(domain, s, plan, params, dyn, place)
    finally:
        release_ahead()
    compile_s = time.perf_counter() - t0

    def run():
        progress.PROGRESS.start(int(plan.keys.shape[0]))
        out = progress.run_in_chunks(lambda k: compiled(params, dyn, place(k)), plan.keys, plan.size)
        return jax.tree.map(lambda a: a[:n_reps], out)  # the devices' padding

    return CompiledBatch(run, compile_s, plan.n_devices, plan.mode)


def run_batch(domain: Domain, s: Settings, dyn: Hypers) -> BatchResult:
    """``compile_batch``, then its run, with the outputs in the results' layout; compile and run times apart."""
    batch = compile_batch(domain, s, dyn)
    t1 = time.perf_counter()
    out, fit, theta = batch.run()
    t2 = time.perf_counter()
    out = {k: _to_layout(v) for k, v in out.items()}
    fit = {k: np.swapaxes(v, 0, 1) for k, v in fit.items()}  # [R, n_sweep, ..] -> [n_sweep, R, ..]
    theta = _to_layout(theta)
    learned = {k: fit.pop(k) for k in [k for k in fit if k.startswith(MODEL_PREFIX)]}
    learned.update({k: out.pop(k) for k in LEARNED_OUTPUTS if k in out})
    shape = (
        len(domain.condition_labels),
        len(row_labels(s)),
        len(sweep_values(s)),
        s.experiment.n_reps,
    )
    return BatchResult(out, fit, theta, shape, batch.compile_s, t2 - t1, batch.n_devices, batch.mode, learned)
