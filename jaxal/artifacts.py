"""A run's learned arrays (``artifacts.npz``) and ``load_run``: a run directory read back as named arrays.

Every run writes beside results.json one ``artifacts.npz`` (NumPy's zip of arrays, written atomically): the
estimated reward weights ``theta``, what the domain learned from them (``R_hat`` over the agent's states or
reward lattice, the tabular ``greedy_policy``, the pendulum's actor and critic weights ``dpg_*``) and the chosen
LSCDE model of every sweep point and repetition (``model_*``: one model per sweep point and repetition, shared
by every condition and method, docs/design.md 2 "Batch layout"). results.json's ``artifacts`` entry names each
array's axes, so ``load_run`` needs nothing but the two files (no JAX import).

A file that is missing, truncated, not jaxal's, or from a newer jaxal is one ``RunFileError`` whose message is one
line naming the file and what is wrong (``python -m jaxal.collect`` prints it and exits 2), never a raw
``zipfile``, ``json`` or ``KeyError`` traceback.
"""

from __future__ import annotations

import functools
import io
import json
import os
import zipfile
import zlib
from typing import NamedTuple

import numpy as np

from jaxal.io import atomic_write
from jaxal.version import __version__

ARTIFACTS_NAME = "artifacts.npz"
RESULTS_NAME = "results.json"
# The JSON Schema (draft 2020-12) of results.json, shipped in the package.
SCHEMA_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "schemas", "results.schema.json")
BATCH_AXES = ("condition", "method", "sweep", "repetition")
# What load_run (and collect) read from results.json: a file without one of these is not a complete jaxal run's.
LOAD_KEYS = ("schema_version", "settings", "conditions", "methods", "batch_axes", "batch_coords", "per_repetition",
             "artifacts")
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


@functools.cache
def schema_version() -> int:
    """The newest results.json schema this jaxal reads: the shipped schema's constant, which tests hold equal to
    the version the runner writes (read from the file so that reading a run imports neither the runner nor JAX)."""
    return int(results_schema()["properties"]["schema_version"]["const"])


class RunFileError(ValueError):
    """A run's file is missing or cannot be read as jaxal wrote it. ``str(err)`` is one line: the file, then what
    is wrong with it; ``err.path`` and ``err.problem`` hold the two parts."""

    def __init__(self, path: str, problem: str) -> None:
        super().__init__(path, problem)  # both in args: the error pickles (a launcher's worker to its parent)
        self.path, self.problem = path, problem

    def __str__(self) -> str:
        return f"{self.path}: {self.problem}"


def run_directory(path: str | os.PathLike) -> str:
    """``path`` as a string, or ``RunFileError`` unless it is a directory."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise RunFileError(path, "no such directory")
    if not os.path.isdir(path):
        raise RunFileError(path, "not a directory (give the run's folder, which holds results.json)")
    return path


def read_results(run_dir: str | os.PathLike) -> dict:
    """``<run_dir>/results.json``, checked to be a complete results file of a jaxal that this one can read.

    Raises ``RunFileError`` for a missing folder or file, a truncated or non-JSON file, a JSON file that is not a
    jaxal run's (no ``schema_version`` or any of ``LOAD_KEYS``), and a schema version newer than ``schema_version()``.
    """
    path = os.path.join(run_directory(run_dir), RESULTS_NAME)
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
    except FileNotFoundError:
        raise RunFileError(path, "missing: not a run directory, or its run did not finish (results.json is "
                                 "written last)") from None
    except (OSError, ValueError) as err:  # ValueError: not UTF-8 text
        raise RunFileError(path, f"cannot be read: {_reason(err)}") from None
    try:
        results = json.loads(text)
    except ValueError as err:
        raise RunFileError(path, f"not valid JSON, truncated? ({err})") from None
    if not isinstance(results, dict) or "schema_version" not in results:
        raise RunFileError(path, "not a jaxal results file (no schema_version)")
    version, newest = results["schema_version"], schema_version()
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise RunFileError(path, f"schema_version {version!r} is not one jaxal writes (1 to {newest})")
    if version > newest:
        raise RunFileError(path, f"schema_version {version} is newer than this jaxal {__version__} reads "
                                 f"({newest}): upgrade jaxal to read it")
    missing = [k for k in LOAD_KEYS if k not in results]
    if missing:
        raise RunFileError(path, f"not a complete jaxal results file: no {', '.join(missing)}")
    return results


def _reason(err: BaseException) -> str:
    return getattr(err, "strerror", None) or str(err) or type(err).__name__


def read_artifacts(run_dir: str | os.PathLike, results: dict) -> dict[str, np.ndarray]:
    """The arrays of the run's artifacts.npz (the file results.json names), checked against the names and shapes
    results.json declares; ``RunFileError`` for a missing, truncated or foreign file."""
    run_dir = run_directory(run_dir)
    entry = results["artifacts"]
    if not (isinstance(entry, dict) and isinstance(entry.get("file"), str) and isinstance(entry.get("arrays"), dict)):
        raise RunFileError(os.path.join(run_dir, RESULTS_NAME), "its artifacts entry names no file and arrays")
    path = os.path.join(run_dir, entry["file"])
    try:
        loaded = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise RunFileError(path, "missing (results.json names it)") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:  # ValueError: neither .npz nor .npy
        raise RunFileError(path, f"not a NumPy .npz file, truncated? ({_reason(err)})") from None
    if not isinstance(loaded, np.lib.npyio.NpzFile):
        raise RunFileError(path, "one .npy array, not an .npz of named arrays")
    with loaded as z:
        try:
            arrays = {name: z[name] for name in z.files}
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as err:
            raise RunFileError(path, f"an array cannot be read, truncated? ({_reason(err)})") from None
    declared = entry["arrays"]
    missing = [name for name in declared if name not in arrays]
    if missing:
        raise RunFileError(path, f"has no {', '.join(missing)}, which results.json declares: not this run's file")
    for name, a in arrays.items():
        want = declared.get(name, {}).get("shape") if isinstance(declared.get(name), dict) else None
        if want is not None and list(a.shape) != list(want):
            raise RunFileError(path, f"{name} has shape {list(a.shape)}, results.json declares {list(want)}: not "
                                     "this run's file")
    return arrays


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


def _declared_axes(declared: dict, name: str) -> list[str] | None:
    entry = declared.get(name)
    return entry.get("axes") if isinstance(entry, dict) else None


def load_run(path: str | os.PathLike) -> Run:
    """A run directory (results.json and artifacts.npz) as named arrays.

    Args:
      path: the run's directory (Hydra's run dir, or one job's directory of a multirun).

    Returns:
      ``Run``: ``run.settings`` (the resolved config), ``run.metrics[name]`` [C, M, n_sweep, n_reps] float64 with
      ``run.coords`` labelling each axis, ``run.artifacts[name]`` (theta, R_hat, the greedy policy or the DPG
      weights, the chosen LSCDE models) with ``run.artifact_axes[name]``, and ``run.results`` (results.json).

    Raises:
      RunFileError: the folder, results.json or artifacts.npz is missing, truncated, not a jaxal run's, or from a
        newer schema version (one line naming the file and what is wrong).
    """
    path = run_directory(path)
    results = read_results(path)
    try:
        metrics = metric_arrays(results)
        axes, coords = tuple(results["batch_axes"]), dict(results["batch_coords"])
    except (KeyError, IndexError, TypeError, ValueError) as err:
        raise RunFileError(os.path.join(path, RESULTS_NAME), "per_repetition does not match conditions, methods "
                           f"and batch_coords ({type(err).__name__}: {err})") from None
    arrays = read_artifacts(path, results)
    declared = results["artifacts"]["arrays"]
    return Run(
        path=path,
        settings=results["settings"],
        axes=axes,
        coords=coords,
        metrics=metrics,
        artifacts=arrays,
        artifact_axes={name: tuple(_declared_axes(declared, name) or axes_of(name, a.ndim))
                       for name, a in arrays.items()},
        results=results,
    )
