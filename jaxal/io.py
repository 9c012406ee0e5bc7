"""Atomic file writes: results, tables and figures appear whole or not at all.

Every file is written through a temporary file in the same folder and ``os.replace`` (atomic on POSIX), so a
run killed at any point leaves the previous complete file or none, never a truncated one. Imports nothing of
jaxal, so a domain's figures can use it without depending on the runner or the report.
"""

from __future__ import annotations

import io
import os
import tempfile
from collections.abc import Callable


def atomic_write(path: str, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (atomic on POSIX)."""
    folder = os.path.dirname(os.path.abspath(path))
    mode = "wb" if isinstance(data, bytes) else "w"
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, mode) as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        # mkstemp creates 0600 files; give results the permissions an ordinary open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_figure(fig, path: str) -> None:
    """Save a matplotlib figure as PNG atomically."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    atomic_write(path, buf.getvalue())


def atomic_plot(path: str, plot: Callable, *args, **kwargs) -> None:
    """Run a plot helper that saves to a path, ``plot(path, *args, **kwargs)``, through a temporary file and a
    rename (for helpers that take a path rather than return a figure)."""
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), prefix=".tmp-", suffix=".png")
    os.close(fd)
    try:
        plot(tmp, *args, **kwargs)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
