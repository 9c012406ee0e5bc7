"""Argument checks of the public API (``jaxal.api``): one ``ValueError`` per bad argument, naming it, the shape and
dtype it needs and what it got, before any kernel runs.

The checks read only shapes and dtypes, which are static under ``jax.jit`` and per instance under ``jax.vmap``, so
they run unchanged while a function is traced. A shape is a tuple of axis names (``("n", "dx")``); ``Dims``
records the size each name took first and which argument gave it, so ``demos_x`` of dimension 2 against
``x_pairs`` of dimension 3 reads ``demos_x: expected a float array [M, H, dx] with dx = 3 (from x_pairs), got
shape (5, 10, 2) float32``.
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

KINDS = {
    "float": "a float array",  # any real number (integers are converted)
    "int": "an integer array",
    "bool": "a boolean array",
}


def _dtype_ok(dtype, kind: str) -> bool:
    if jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
        return False
    if kind == "int":
        return np.issubdtype(dtype, np.integer)
    if kind == "bool":
        return np.issubdtype(dtype, np.bool_)
    return np.issubdtype(dtype, np.integer) or np.issubdtype(dtype, np.floating)


def _shape_dtype(value: Any) -> tuple[tuple[int, ...], Any] | None:
    """(shape, dtype) of an array, tracer or nested list of numbers; None if it is none of them."""
    if hasattr(value, "shape") and hasattr(value, "dtype"):
        return tuple(value.shape), value.dtype
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):  # ragged lists
        return None
    if arr.dtype == object or arr.dtype.kind in "USV":
        return None
    return arr.shape, arr.dtype


def _dtype_name(dtype) -> str:
    return str(dtype) if jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key) else np.dtype(dtype).name


def _shape_text(shape: tuple[int, ...]) -> str:
    return "()" if not shape else f"({', '.join(str(d) for d in shape)})" if len(shape) > 1 else f"({shape[0]},)"


class Dims:
    """The sizes of named axes, shared by the arguments of one call (the first argument with an axis fixes it)."""

    def __init__(self, **known: tuple[int, str]):
        self.sizes: dict[str, tuple[int, str]] = dict(known)

    def array(self, name: str, value: Any, axes: tuple[str, ...], kind: str = "float", hint: str = "") -> None:
        """Raise ValueError unless ``value`` is an array of ``kind`` whose shape matches ``axes``."""
        got = _shape_dtype(value)
        bound = [f"{a} = {self.sizes[a][0]} (from {self.sizes[a][1]})" for a in axes if a in self.sizes]
        want = f"{KINDS[kind]} [{', '.join(axes)}]" + (f" with {', '.join(bound)}" if bound else "")
        hint = f" ({hint})" if hint else ""
        if got is None:
            raise ValueError(f"{name}: expected {want}, got {type(value).__name__}{hint}")
        shape, dtype = got
        ok = len(shape) == len(axes) and all(
            a not in self.sizes or self.sizes[a][0] == d for a, d in zip(axes, shape, strict=True))
        if not ok or not _dtype_ok(dtype, kind):
            raise ValueError(f"{name}: expected {want}, got shape {_shape_text(shape)} {_dtype_name(dtype)}{hint}")
        for a, d in zip(axes, shape, strict=True):
            self.sizes.setdefault(a, (int(d), name))


def scalar(name: str, value: Any) -> None:
    """Raise ValueError unless ``value`` is a real number or a 0-d float array (a traced scalar included)."""
    Dims().array(name, value, (), "float")


def key(name: str, value: Any) -> None:
    """Raise ValueError unless ``value`` is one PRNG key: ``jax.random.key(seed)`` or a uint32[2] raw key."""
    if hasattr(value, "dtype") and jax.dtypes.issubdtype(value.dtype, jax.dtypes.prng_key):
        if tuple(value.shape) != ():
            raise ValueError(f"{name}: expected one PRNG key (jax.random.key(seed)), got a key array of shape "
                             f"{_shape_text(tuple(value.shape))} (vmap over keys instead)")
        return
    got = _shape_dtype(value)
    if got is None or got[0] != (2,) or np.dtype(got[1]) != np.uint32:
        what = type(value).__name__ if got is None else f"shape {_shape_text(got[0])} {np.dtype(got[1]).name}"
        raise ValueError(f"{name}: expected one PRNG key (jax.random.key(seed), or uint32 (2,)), got {what}")


def instance(name: str, value: Any, cls: type, what: str) -> None:
    """Raise ValueError unless ``value`` is a ``cls`` (``what`` says how to make one)."""
    if not isinstance(value, cls):
        raise ValueError(f"{name}: expected {what}, got {type(value).__name__}")
