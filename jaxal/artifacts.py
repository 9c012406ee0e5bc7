"""A run's learned arrays (``artifacts.npz``) and ``load_run``: a run directory read back as named arrays.

Every run writes beside results.json one ``artifacts.npz`` (NumPy's zip of arrays, written atomically): the
estimated reward weights ``theta``, what the domain learned from them (``R_hat`` over the agent's states or
reward lattice, the tabular ``greedy_policy``, the pendulum's actor and critic weights ``dpg_*``) and the chosen
LSCDE model of every sweep point and repetition (``model_*``: one model per sweep point and repetition, shared
by every condition and method, docs/design.md 2 "Batch layout"). results.json's ``artifacts`` entry names each
array's axes, so ``load_run`` needs nothing but the two files (no JAX import).
"""

from __future__ import annotations

import io
import json
import os
from typing import NamedTuple

import numpy as np

from jaxal.io import atomic_write

ARTIFACTS_NAME = "artifacts.npz"
RESULTS_NAME = "results.json"
# The JSON Schema (draft 2020-12) of results.json, shipped in the package.
SCHEMA_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "schemas", "results.schema.json")
BATCH_AXES = ("condition", "method", "sweep", "repetition")
MODEL_AXES = ("sweep", "repetition")
# The trailing axes of the arrays every domain may write (the leading ones: BATCH_AXES, or MODEL_AXES for model_*).
TRAILING_AXES = {
    "theta": ("feature",),  # the unit direction theta / |theta| (0 stays 0)
    "theta_raw": ("feature",),  # as learned: its scale is defined only where reirl_scale_defined is 1
    "R_hat": ("state",),  # theta_raw^T psi, as learned
    "R_hat_normalised": ("state",),  # R_hat / max |R_hat| per instance, as the figures show it
    "greedy_policy": ("state",),
    "model_alpha": ("kernel",),
    "model_per_dim_alpha": ("kernel",),
    "model_kernel_mask": ("kernel",),
    "model_u": ("kernel", "expert_dim"),
    "model_v": ("kernel", "agent_dim"),
    "model_x_mean": ("expert_dim",),
    "model_x_scale": ("expert_dim",),
    "model_y_mean": ("agent_dim",),
    "model_y_scale": ("agent_dim",),
    "model_per_dim_sigma": ("joint_dim",),  # expert dimensions first
    "model_per_dim_scale": ("joint_dim",),
    "dpg_actor_theta": ("dpg_feature",),
    "dpg_critic_w": ("dpg_feature",),
    "dpg_critic_v": ("dpg_feature",),
}


def axes_of(name: str, ndim: int) -> list[str]:
    """The axis names of artifact ``name`` with ``ndim`` dimensions (``dim<i>`` where a trailing axis has none)."""
    lead = MODEL_AXES if name.startswith("model_") else BATCH_AXES
    trailing = list(TRAILING_AXES.get(name, ()))[: max(ndim - len(lead), 0)]
    trailing += [f"dim{i}" for i in range(len(lead) + len(trailing), ndim)]
    return [*lead[:ndim], *trailing]


def describe(arrays: dict[str, np.ndarray]) -> dict:
    """results.json's ``artifacts`` entry: the file and each array's axes, shape and dtype."""
    return {
        "file": ARTIFACTS_NAME,
        "arrays": {name: {"axes": axes_of(name, a.ndim), "shape": list(a.shape), "dtype": str(a.dtype)}
                   for name, a in arrays.items()},
    }


def write(out_dir: str, arrays: dict[str, np.ndarray]) -> None:
    """``<out_dir>/artifacts.npz`` (compressed), atomically."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write(os.path.join(out_dir, ARTIFACTS_NAME), buf.getvalue())


def results_schema() -> dict:
    """The JSON Schema of results.json (validate with e.g. ``jsonschema.validate(results, results_schema())``)."""
    with open(SCHEMA_PATH) as fh:
        return json.load(fh)


class Run(NamedTuple):
    """A run directory read back by ``load_run``.

    Fields:
      path: the run directory.
      settings: the resolved config (results.json's ``settings``).
      axes: the batch axes, ``("condition", "method", "sweep", "repetition")``.
      coords: axis -> its labels: the domain's conditions, the methods, the swept numbers of paired samples, the
        repetition indices.
      metrics: name -> [C, M, n_sweep, n_reps] float64 per-repetition metrics (NaN where results.json has null).
      artifacts: name -> array of artifacts.npz (theta, R_hat, greedy_policy, model_*, dpg_*).
      artifact_axes: name -> the axis names of ``artifacts[name]``.
      results: results.json as read.
    """

    path: str
    settings: dict
    axes: tuple[str, ...]
    coords: dict
    metrics: dict
    artifacts: dict
    artifact_axes: dict
    results: dict


def metric_arrays(results: dict) -> dict[str, np.ndarray]:
    """results.json's ``per_repetition`` (flattened conditions x sweep -> method -> metric -> [R]) as
    name -> [C, M, n_sweep, n_reps] arrays."""
    coords = results["batch_coords"]
    n_c, n_s = len(coords["condition"]), len(coords["sweep"])
    per_rep, labels, methods = results["per_repetition"], results["conditions"], results["methods"]
    names = list(dict.fromkeys(k for cond in per_rep.values() for meth in cond.values() for k in meth))
    out = {}
    for name in names:
        # the flattened label of condition c and sweep point s is labels[c * n_sweep + s] (runner.flatten_sweep)
        rows = [[per_rep[labels[c * n_s + s]][m][name] for s in range(n_s)] for c in range(n_c) for m in methods]
        a = np.asarray([[np.nan if v is None else v for v in reps] for row in rows for reps in row], np.float64)
        out[name] = a.reshape(n_c, len(methods), n_s, -1)
    return out


def load_run(path: str | os.PathLike) -> Run:
    """A run directory (results.json and artifacts.npz) as named arrays.

    Args:
      path: the run's directory (Hydra's run dir, or one job's directory of a multirun).

    Returns:
      ``Run``: ``run.settings`` (the resolved config), ``run.metrics[name]`` [C, M, n_sweep, n_reps] float64 with
      ``run.coords`` labelling each axis, ``run.artifacts[name]`` (theta, R_hat, the greedy policy or the DPG
      weights, the chosen LSCDE models) with ``run.artifact_axes[name]``, and ``run.results`` (results.json).
    """
    path = os.fspath(path)
    with open(os.path.join(path, RESULTS_NAME)) as fh:
        results = json.load(fh)
    npz = os.path.join(path, results["artifacts"]["file"])
    with np.load(npz, allow_pickle=False) as z:
        arrays = {name: z[name] for name in z.files}
    declared = results["artifacts"]["arrays"]
    return Run(
        path=path,
        settings=results["settings"],
        axes=tuple(results["batch_axes"]),
        coords=dict(results["batch_coords"]),
        metrics=metric_arrays(results),
        artifacts=arrays,
        artifact_axes={name: tuple(declared[name]["axes"]) if name in declared else tuple(axes_of(name, a.ndim))
                       for name, a in arrays.items()},
        results=results,
    )
