"""The machine, the versions and the source revision that a run records: results.json's ``environment``
(``jaxal.runner``), REPORT.md's machine section (``jaxal.reproduce``) and the bench's ``machine`` (benchmarks/).

One probe for the three, so that they read the CPU, the versions and git the same way; each writer picks and names
its own keys from these. Light to import (no JAX, no Hydra): ``devices`` imports JAX when it is called, so the
reproduction can record the versions before its arguments are checked and JAX starts.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import subprocess
from typing import NamedTuple

from jaxal import paths


class CPU(NamedTuple):
    """What /proc/cpuinfo says (Linux); empty where it cannot be read."""

    model: str | None  # "model name" of the first processor
    cache: str | None  # its "cache size"
    flags: tuple[str, ...]  # its instruction-set flags
    physical_cores: int | None  # distinct (physical id, core id) pairs


def cpu() -> CPU:
    model, cache, flags, cores = None, None, "", set()
    try:
        with open("/proc/cpuinfo") as fh:
            phys = None
            for line in fh:
                key, _, value = line.partition(":")
                key, value = key.strip(), value.strip()
                if key == "model name" and model is None:
                    model = value
                elif key == "cache size" and cache is None:
                    cache = value
                elif key == "flags" and not flags:
                    flags = value
                elif key == "physical id":
                    phys = value
                elif key == "core id":
                    cores.add((phys, value))
    except OSError:
        pass
    return CPU(model, cache, tuple(flags.split()), len(cores) or None)


def cpu_model() -> str:
    """The CPU's model name, else what ``platform`` knows of the processor."""
    return cpu().model or platform.processor() or platform.machine()


def dist_version(name: str) -> str | None:
    """The installed version of the distribution ``name``; None where it is not installed."""
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def load_average() -> tuple[float, float, float] | None:
    """The 1, 5 and 15 minute load averages; None where the system has none."""
    try:
        return os.getloadavg()
    except OSError:
        return None


def git_revision(repo: str | None = None, short: bool = False) -> tuple[str | None, bool | None]:
    """(commit, whether tracked files differ from it) of the checkout ``repo`` (default: the one jaxal runs from,
    ``paths.CHECKOUT_DIR``); ``short``: the abbreviated commit. (None, None) for an installed package (never the
    repository around a virtualenv), without git, or outside a repository."""
    repo = paths.CHECKOUT_DIR if repo is None else repo
    if repo is None:
        return None, None
    try:
        def git(*args):
            return subprocess.run(["git", "-C", repo, *args], capture_output=True, text=True, timeout=10,
                                  check=True).stdout.strip()

        commit = git("rev-parse", *(["--short"] if short else []), "HEAD")
        return commit, bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return None, None


def devices() -> dict:
    """The JAX devices: the first one's platform and kind, every device by name, their global count and whether
    float64 is on (imports and so starts JAX)."""
    import jax

    devs = jax.devices()
    return {"platform": devs[0].platform, "devices": [str(d) for d in devs], "device_kind": devs[0].device_kind,
            "n_devices": jax.device_count(), "x64": bool(jax.config.read("jax_enable_x64"))}
