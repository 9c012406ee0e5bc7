"""Domains by name: the entry-point group ``jaxal.domains``, each entry naming a ``DomainSpec``.

The built-in domains register in jaxal's own pyproject.toml exactly as a third-party package does (docs/domains.md):

    [project.entry-points."jaxal.domains"]
    grid3d2d = "jaxal.domains.grid3d2d:SPEC"

Names come from the installed metadata alone, so listing and checking a name imports no domain (and no JAX):
``config.load`` rejects bad input before any domain is imported. A domain's module is imported on the first ``get``.
A checkout run in place without being installed has no metadata of its own; its built-ins are then read from the
same table in its pyproject.toml.
"""

from __future__ import annotations

import functools
import importlib
import os
import tomllib
from importlib import metadata
from typing import Any

from jaxal.errors import ConfigError

GROUP = "jaxal.domains"
DISTRIBUTION = "jaxal"


@functools.cache
def entry_points() -> dict[str, tuple[metadata.EntryPoint, ...]]:
    """Every registered name -> its entry points (more than one where two packages claim the same name)."""
    found: dict[str, list[metadata.EntryPoint]] = {}
    eps = list(metadata.entry_points(group=GROUP))
    if not any(_distribution(ep) == DISTRIBUTION for ep in eps):
        eps = [*_checkout_entry_points(), *eps]
    for ep in eps:
        same = found.setdefault(ep.name, [])
        if all(ep.value != other.value for other in same):  # one package seen twice on sys.path is one entry
            same.append(ep)
    return {name: tuple(v) for name, v in found.items()}


def package_of(name: str) -> dict:
    """The installed distribution that registers domain ``name``: ``{"name", "version"}`` (jaxal itself for the
    built-ins; both None where the entry has no installed metadata, e.g. a checkout run in place)."""
    eps = entry_points().get(name, ())
    dist = getattr(eps[0], "dist", None) if eps else None
    if dist is None:
        return {"name": DISTRIBUTION if eps and eps[0].value.startswith("jaxal.") else None, "version": None}
    return {"name": _distribution(eps[0]), "version": dist.version}


def names() -> list[str]:
    """The registered domain names, sorted."""
    return sorted(entry_points())


def get(name: str) -> Any:
    """The ``DomainSpec`` registered as ``name`` (its module imported on first use), or a ConfigError listing the
    registered names."""
    eps = entry_points()
    if name not in eps:
        raise ConfigError("domain", name, f"allowed: {', '.join(names())}")
    if len(eps[name]) > 1:
        raise ConfigError("domain", name, "registered more than once: " + ", ".join(
            f"{ep.value} ({_distribution(ep) or 'unknown package'})" for ep in eps[name]))
    return _load(eps[name][0])


@functools.cache
def _load(ep: metadata.EntryPoint) -> Any:
    from jaxal.domains.base import DomainSpec

    module = importlib.import_module(ep.module)
    spec = getattr(module, ep.attr, None) if ep.attr else module
    if not isinstance(spec, DomainSpec):
        raise TypeError(f"jaxal: the domain entry point {ep.name} = {ep.value!r} is not a {DomainSpec.__name__}"
                        f" (it is a {type(spec).__name__})")
    return spec


def _distribution(ep: metadata.EntryPoint) -> str | None:
    dist = getattr(ep, "dist", None)
    return None if dist is None else dist.metadata["Name"]


def _checkout_entry_points() -> list[metadata.EntryPoint]:
    from jaxal.paths import CHECKOUT_DIR

    if CHECKOUT_DIR is None:
        return []
    with open(os.path.join(CHECKOUT_DIR, "pyproject.toml"), "rb") as fh:
        table = tomllib.load(fh).get("project", {}).get("entry-points", {}).get(GROUP, {})
    return [metadata.EntryPoint(name=name, value=value, group=GROUP) for name, value in table.items()]
