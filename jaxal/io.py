"""Atomic file writes: results, tables and figures appear whole or not at all.

Every file is written through a temporary file in the same folder and ``os.replace`` (atomic on POSIX), so a
run killed at any point leaves the previous complete file or none, never a truncated one. Imports nothing of
jaxal, so a domain's figures can use it without depending on the runner or the report.
"""

from __future__ import annotations

import io
import os
import tempfile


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


def new_figure(**kwargs):
    """A matplotlib ``Figure`` on its own Agg canvas (``kwargs``: ``Figure``'s, e.g. ``figsize``, ``layout``).

    pyplot is never used, so the caller's backend (a notebook's inline one) and pyplot's list of open figures are
    left as they are; the figure is freed with its last reference.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path: str, tight: bool = True) -> None:
    """Save a matplotlib figure atomically, in the format of the path's extension (``png``, ``pdf``, ``svg``),
    with the permissions of every other output (``atomic_write``)."""
    buf = io.BytesIO()
    fmt = os.path.splitext(path)[1].lstrip(".").lower() or "png"
    fig.savefig(buf, format=fmt, dpi=120, **({"bbox_inches": "tight"} if tight else {}))
    atomic_write(path, buf.getvalue())
