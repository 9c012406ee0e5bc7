"""One run of a domain's experiment: build, one batched call, the host forward-RL stage if any, then results.json,
tables and figures.

Knows nothing domain-specific: a domain provides ``build(settings) -> Domain``, ``tables(settings)`` (which
metrics go in which table), ``figures(...)`` and ``forward_rl``. Forward RL is a stage with two implementations:
inside ``Domain.evaluate`` (value iteration, within the batch's jitted call; ``forward_rl`` is None) or a host
stage after the batch, ``forward_rl(res, domain, settings, stage) -> ForwardRLResult`` (COPDAC-Q in chunks with
progress), whose per-repetition metrics join the batch's. Every domain writes one results.json schema
(``RESULT_KEYS``): the per-repetition metrics as condition -> method -> metric -> [n_reps], and the domain's own
fields under ``domain_results``.
"""

from __future__ import annotations

import logging
import os
import platform
import time

import jax
import numpy as np

from jaxal import artifacts, config, machine, report
from jaxal.core import reirl
from jaxal.domains.base import ForwardRLResult, TableSpec  # noqa: F401  (TableSpec re-exported)
from jaxal.engine import batch, devices, plan
from jaxal.engine.ahead import CompileAhead
from jaxal.version import __version__

# The top-level keys of results.json, the same for every domain (jaxal/schemas/results.schema.json describes
# them; SCHEMA_VERSION changes whenever a key or a field's meaning does).
SCHEMA_VERSION = 2
RESULT_KEYS = ("schema_version", "domain", "experiment", "settings", "conditions", "methods", "sweep",
               "batch_shape", "batch_axes", "batch_coords", "per_repetition", "lscde", "summary", "timing",
               "sharding", "environment", "domain_results", "artifacts")
BATCH_AXES = artifacts.BATCH_AXES


log = logging.getLogger(__name__)


def stage(message: str) -> float:
    """Log a progress line (stages with their timings; Hydra's job logging sends it to the console and jaxal.log)
    and return the current time."""
    log.info(message)
    return time.perf_counter()


def environment(domain: str | None = None) -> dict:
    """Versions, the source revision and the device, for results.json; ``domain_package``: the distribution that
    registers ``domain`` and its version (a plug-in's own package)."""
    from jaxal import registry

    dev = machine.devices()
    commit, dirty = machine.git_revision()
    return {
        "jaxal": __version__,
        "domain_package": registry.package_of(domain) if domain else {"name": None, "version": None},
        "jax": jax.__version__,
        "jaxlib": machine.dist_version("jaxlib"),
        "numpy": np.__version__,
        "git_commit": commit,
        "git_dirty": dirty,
        "python": platform.python_version(),
        "device": dev["devices"][0],
        "platform": dev["platform"],
        "n_devices": dev["n_devices"],
        "x64": dev["x64"],
        "machine": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
    }


def sweep_columns(domain, s: config.Settings) -> list[dict] | None:
    """Per table condition (goal x sweep point), the sweep's variables in their own columns; None without a sweep
    (the tables then keep ``report.CSV_HEADER`` exactly)."""
    if s.experiment.sweep.n_paired is None:
        return None
    crossed = plan.unpaired_swept(s)
    return [{"condition_label": c, "n_paired": n, **({"n_unpaired": m} if crossed else {})}
            for c in domain.condition_labels for n, m in plan.sweep_points(s)]


def batch_coords(domain, s: config.Settings) -> dict:
    """The labels of each batch axis: the domain's conditions, the methods, the sweep's n_paired, repetitions."""
    return {"condition": list(domain.condition_labels), "method": list(plan.row_labels(s)),
            "sweep": list(plan.point_labels(s)), "repetition": list(range(s.experiment.n_reps))}


def learned_arrays(res: batch.BatchResult, forward: ForwardRLResult | None) -> dict[str, np.ndarray]:
    """What artifacts.npz holds: theta, the domain's learned outputs, the forward-RL stage's weights, and the
    chosen LSCDE models (their widths and lambda from the fit's diagnostics, the rest from ``res.learned``)."""
    raw = np.asarray(res.theta)
    out = {"theta": unit_direction(raw), "theta_raw": raw}
    learned = dict(res.learned or {})
    out.update({k: v for k, v in learned.items() if not k.startswith(batch.MODEL_PREFIX)})
    if "R_hat" in out:
        out["R_hat_normalised"] = max_normalised(np.asarray(out["R_hat"]))
    if forward is not None and forward.artifacts:
        out.update({k: np.asarray(v) for k, v in forward.artifacts.items()})
    widths = {"sigma": "model_sigma", "lambda": "model_lambda", "per_dim_sigma": "model_per_dim_sigma",
              "per_dim_scale": "model_per_dim_scale", "per_dim_lambda": "model_per_dim_lambda"}
    out.update({name: np.asarray(res.fit[k]) for k, name in widths.items() if k in res.fit})
    out.update({k: v for k, v in learned.items() if k.startswith(batch.MODEL_PREFIX)})
    return {k: np.asarray(v) for k, v in out.items()}


def unit_direction(theta: np.ndarray) -> np.ndarray:
    """theta / |theta| over the last axis (0 stays 0): the reward's direction, the result of every REIRL run (an
    unbounded dual has no other; ``reirl_scale_defined``)."""
    norm = np.linalg.norm(theta.astype(np.float64), axis=-1, keepdims=True)
    return (theta / np.where(norm > 0, norm, 1.0)).astype(theta.dtype)


def max_normalised(reward: np.ndarray) -> np.ndarray:
    """reward / max |reward| over the last axis (0 stays 0), per instance: R_hat as the figures show it."""
    scale = np.max(np.abs(reward), axis=-1, keepdims=True)
    return (reward / np.where(scale > 0, scale, 1.0)).astype(reward.dtype)


def include_by_condition(domain, s: config.Settings) -> np.ndarray:
    """[C, M] False where a combination has no meaning (the Optimal row without an agent ground truth)."""
    truth = np.asarray(domain.condition_has_truth, bool)
    methods = np.asarray([m == "Optimal" for m in plan.row_methods(s)])
    return ~(methods[None, :] & ~truth[:, None])


def condition_labels(domain, s: config.Settings) -> list[str]:
    """Labels of the table's condition column: goals, or sweep values when the batch has a sweep axis."""
    if s.experiment.sweep.n_paired is None:
        return list(domain.condition_labels)
    # With an unpaired sweep each point is (n_paired, n_unpaired); otherwise the labels are n_paired's alone.
    sweep = [f"{n} n_unpaired={m}" if plan.unpaired_swept(s) else str(n) for n, m in plan.sweep_points(s)]
    if len(domain.condition_labels) == 1:
        return sweep
    return [f"{c} n_paired={n}" for c in domain.condition_labels for n in sweep]


def flatten_sweep(a: np.ndarray) -> np.ndarray:
    """[C, M, n_sweep, R, ...] -> [C * n_sweep, M, R, ...] (sweep points become table conditions)."""
    C, M, S = a.shape[:3]
    return np.moveaxis(a, 2, 1).reshape((C * S, M) + a.shape[3:])


def include_points(domain, s: config.Settings) -> np.ndarray:
    """[C, M, S] False where a combination has no meaning: the Optimal row without an agent ground truth, and a
    mapping at a sweep point without samples to learn it from (``plan.applicable``)."""
    return include_by_condition(domain, s)[:, :, None] & plan.applicable(s)[None]


def include_mask(domain, s: config.Settings) -> np.ndarray:
    """[C', M] ``include_points`` with the sweep points as table conditions (``flatten_sweep``)."""
    return flatten_sweep(include_points(domain, s))


def without_inapplicable(res: batch.BatchResult, s: config.Settings) -> batch.BatchResult:
    """The batch with NaN in its float metrics where a method had no samples to learn from (``plan.applicable``),
    so no table or figure reads a number computed from nothing (the per-repetition CSV leaves those rows out and
    the summary does not count them); unchanged where every point applies."""
    ok = plan.applicable(s)  # [M, S]
    if ok.all():
        return res
    metrics = {}
    for k, v in res.metrics.items():
        v = np.asarray(v)
        keep = ok.reshape((1, *ok.shape) + (1,) * (v.ndim - 3))
        metrics[k] = np.where(keep, v, np.nan).astype(v.dtype) if np.issubdtype(v.dtype, np.floating) else v
    return res._replace(metrics=metrics)


def _applicable(v, ok: np.ndarray | None) -> np.ndarray:
    """The entries of a metric [C, M, S, ...] at applicable (method, sweep point)s, flattened (all without ok)."""
    v = np.asarray(v)
    if ok is None:
        return v.ravel()
    return np.moveaxis(v, 0, 2)[ok].ravel()  # [M, S, C, ...][ok] -> [n_ok, C, ...]


def summary(res: batch.BatchResult, s: config.Settings) -> dict:
    """What fell back or failed to converge, counted over the whole batch (never hidden), at the applicable
    (method, sweep point)s (``plan.applicable``: a mapping with no samples to learn from is not counted)."""
    m = res.metrics
    methods = plan.row_labels(s)
    ok = plan.applicable(s)
    ok = None if ok.all() else ok
    grad = {meth: float(np.median(_applicable(m["reirl_grad_norm"][:, i:i + 1], None if ok is None else ok[i:i + 1])))
            for i, meth in enumerate(methods)}
    # The plain fit's diagnostics [S, R]: a point with fewer than 2 pairs has a fit that no method uses.
    plain = np.asarray([n >= 2 for n, _ in plan.sweep_points(s)])

    def fit_count(key: str) -> int:
        return int(np.sum(np.asarray(res.fit[key])[plain]))

    return {
        "lscde_fallbacks": int(np.sum(_applicable(m["lscde_fallbacks"], ok))),
        "lscde_all_alpha_zero": fit_count("all_alpha_zero"),
        "reirl_nonfinite_steps": int(np.sum(_applicable(m["reirl_nonfinite_steps"], ok))),
        "constant_rewards": int(np.sum(_applicable(m["constant_reward"], ok))) if "constant_reward" in m else 0,
        "argmax_unstable": int(np.sum(~_applicable(m["argmax_stable"], ok).astype(bool)))
        if "argmax_stable" in m else 0,
        **({"vi_residual_max": float(np.max(_applicable(m["vi_residual"], ok)))} if "vi_residual" in m else {}),
        "reirl_grad_norm_median": grad,
        **convergence(m, ok),
        "sigma_at_edge": fit_count("sigma_at_edge"),
        "lambda_at_edge": fit_count("lambda_at_edge"),
        # A coupling that stopped on its cap is counted (and per repetition in results.json's lscde), never hidden.
        **({"coupling_not_converged": int(np.sum(~res.fit["coupling_converged"].astype(bool)))}
           if "coupling_converged" in res.fit else {}),
    }


def convergence(m: dict, ok: np.ndarray | None = None) -> dict:
    """How many iterations REIRL and value iteration used and why REIRL stopped, over the whole batch (its
    applicable [M, S] (method, sweep point)s where ``ok`` is given)."""
    out = {}
    if "reirl_iters" in m:
        iters = _applicable(m["reirl_iters"], ok)
        reasons = _applicable(m["reirl_stop_reason"], ok)
        out["reirl_iters"] = _distribution(iters)
        out["reirl_stop_reasons"] = {name: int(np.sum(reasons == i)) for i, name in enumerate(reirl.STOP_REASONS)}
        # Only a bounded dual's maximiser (the gradient stop) has a scale; elsewhere theta's direction is the result.
        defined = int(np.sum(reasons == reirl.STOP_GRADIENT))
        out["reward_scale"] = {"defined": defined, "direction_only": int(reasons.size) - defined}
    if "vi_sweeps" in m:
        out["vi_sweeps"] = _distribution(_applicable(m["vi_sweeps"], ok))
    return out


def convergence_line(c: dict) -> str:
    """One console line of ``convergence``, in words."""
    return report.convergence_text(c)


def _distribution(v: np.ndarray) -> dict:
    q = np.percentile(v, [0, 50, 90, 100])
    return {"min": int(q[0]), "median": float(q[1]), "p90": float(q[2]), "max": int(q[3]), "mean": float(np.mean(v))}


def per_repetition(res: batch.BatchResult, labels: list[str], methods, applicable: np.ndarray | None = None
                   ) -> dict:
    """condition -> method -> metric -> [n_reps] values; null for every metric, counts and flags included, where
    ``applicable`` [C', M] (``plan.applicable`` with the sweep points as conditions) says a method had nothing
    to learn from."""
    flat = {k: flatten_sweep(v) for k, v in res.metrics.items()}

    def values(v, ci, mi):
        return v[ci, mi] if applicable is None or applicable[ci, mi] else [None] * v.shape[2]

    return {
        cond: {meth: {k: values(v, ci, mi) for k, v in flat.items()} for mi, meth in enumerate(methods)}
        for ci, cond in enumerate(labels)
    }


def merge_metrics(res: batch.BatchResult, extra: dict) -> batch.BatchResult:
    """The batch with a host stage's per-repetition metrics [C, M, n_sweep, n_reps] beside its own."""
    clash = sorted(set(extra) & set(res.metrics))
    if clash:
        raise ValueError(f"forward_rl metrics {clash} already exist in the batch's metrics")
    for name, v in extra.items():
        if np.shape(v)[:4] != tuple(res.batch_shape):
            raise ValueError(f"forward_rl metric {name!r} has shape {np.shape(v)}, not the batch's {res.batch_shape}")
    return res._replace(metrics={**res.metrics, **extra})


def headline(spec, flat: dict, labels: list[str], methods: list[str], include: np.ndarray) -> str:
    """One line of a run's first table: its first metric's mean over the repetitions, per condition, for the first
    method (what a multirun prints per job in place of the full tables)."""
    metric = spec.metrics[0]
    values = np.asarray(flat[metric], np.float64)[:, 0]  # [C', R] of the first method
    cells = [f"{np.nanmean(v):.{spec.digits}f}" if include[c, 0] else "-" for c, v in enumerate(values)]
    shown = " / ".join(cells) if len(cells) <= 6 else f"{' / '.join(cells[:6])} / ... ({len(cells)} conditions)"
    name = spec.method_labels.get(methods[0], methods[0]) if spec.method_labels else methods[0]
    return f"{name} {metric} {shown} ({', '.join(labels[:6])}{', ...' if len(labels) > 6 else ''})"


def run(settings: config.Settings, resolved: dict, out_dir: str, t_start: float, tables_to_console: bool = True,
        job_line: str | None = None, ahead: CompileAhead | None = None) -> dict:
    """Run ``settings``' experiment and write every output into ``out_dir``; returns results.json's content.

    The tables go to the console, unless ``tables_to_console`` is False (a multirun job): the run then prints one
    line, ``job_line`` (the job's number and overrides) with its first table's headline, its time and its folder;
    the full tables are in the folder either way. ``ahead``: the caller's batches compiled in the background
    (``jaxal.reproduce``); the batch takes its own from there if it is compiled."""
    devices.request_cpu_devices(settings)
    devices.device_count(settings)  # more devices than JAX sees: a ConfigError before any work
    module = config.domain_module(settings.domain.name)
    forward_rl = module.forward_rl
    os.makedirs(out_dir, exist_ok=True)
    t = stage(f"domain {settings.domain.name}: building")
    domain = module.build(settings)
    jax.block_until_ready(domain.params)
    build_s = time.perf_counter() - t
    dtype = np.float64 if settings.experiment.x64 else np.float32
    stage(f"built in {build_s:.2f} s; compiling and running the batch")
    res = without_inapplicable(batch.run_batch(domain, settings, config.hypers(settings, dtype), ahead), settings)
    stage(f"batch {res.batch_shape} [conditions, methods, sweep, reps]: compile {res.compile_s:.2f} s, "
          f"run {res.run_s:.2f} s")
    ok = plan.applicable(settings)
    stage(convergence_line(convergence(res.metrics, None if ok.all() else ok)))
    batch_compile_s, batch_run_s = res.compile_s, res.run_s
    forward: ForwardRLResult | None = None
    if forward_rl is not None:
        forward = forward_rl(res, domain, settings, stage)
        res = merge_metrics(res, forward.metrics)

    labels = condition_labels(domain, settings)
    methods = list(plan.row_labels(settings))  # methods x reward estimators (irl.solvers)
    include = include_mask(domain, settings)
    flat = {k: flatten_sweep(v) for k, v in res.metrics.items()}
    columns = sweep_columns(domain, settings)
    console = []
    for spec in module.tables(settings):
        names = [spec.method_labels.get(m, m) for m in methods] if spec.method_labels else methods
        rows = report.long_rows(flat, names, labels, spec.metrics, include, columns)
        rows = report.with_paper(rows, spec.paper, dict(zip(names, methods, strict=True)))
        console.append(report.write_table(out_dir, spec.name, rows, spec.title, spec.labels, spec.digits,
                                          spec.paper, spec.note, order=labels))
    figures = module.figures
    if settings.experiment.figures and figures is not None:
        if forward is None:
            figures(res, domain, settings, out_dir)
        else:  # a host stage's figures read its outputs too
            figures(res, domain, settings, out_dir, forward)
    report.atomic_write(os.path.join(out_dir, report.PER_REPETITION_NAME), report.per_repetition_csv(
        res.metrics, domain.condition_labels, methods, plan.point_labels(settings),
        include_points(domain, settings),
        unpaired=[m for _, m in plan.sweep_points(settings)] if plan.coupled(settings) else None))
    learned = learned_arrays(res, forward)
    artifacts.write(out_dir, learned)
    compile_s = batch_compile_s + (forward.compile_s if forward is not None else 0.0)
    run_s = batch_run_s + (forward.run_s if forward is not None else 0.0)
    total_s = time.perf_counter() - t_start
    results = {
        "schema_version": SCHEMA_VERSION,
        "domain": settings.domain.name,
        "experiment": settings.experiment.name,
        "settings": resolved,
        "conditions": labels,
        "methods": methods,
        "sweep": {"n_paired": list(plan.point_labels(settings)),
                  **({"n_unpaired": [m for _, m in plan.sweep_points(settings)]} if plan.coupled(settings) else {})},
        "batch_shape": list(res.batch_shape),
        "batch_axes": list(BATCH_AXES),
        "batch_coords": batch_coords(domain, settings),
        "per_repetition": per_repetition(res, labels, methods, flatten_sweep(
            np.broadcast_to(plan.applicable(settings)[None], res.batch_shape[:3]))),
        "lscde": {k: v for k, v in res.fit.items()},
        "summary": {**summary(res, settings), **(forward.summary if forward is not None else {})},
        "timing": {"build_s": build_s, "batch_compile_s": batch_compile_s, "batch_run_s": batch_run_s,
                   "compile_s": compile_s, "run_s": run_s, "total_s": total_s},
        "sharding": {"devices": res.n_devices, "mode": res.sharding},
        "environment": environment(settings.domain.name),
        "domain_results": forward.domain_results if forward is not None else {},
        "artifacts": artifacts.describe(learned),
    }
    report.write_json(os.path.join(out_dir, "results.json"), results)
    if tables_to_console:
        print("\n".join(console), flush=True)
        stage(f"wrote results to {out_dir} (total {total_s:.1f} s)")
    else:
        specs = module.tables(settings)
        line = headline(specs[0], flat, labels, methods, include) if specs else "no table"
        print(f"{job_line or 'job'}: {line}; {total_s:.1f} s; {out_dir}", flush=True)
    return results
