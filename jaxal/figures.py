"""What every figure of jaxal shares: integer ticks on a grid, one labelled colour bar for panels on one scale, and
the check that no two pieces of text overlap (tests/test_figures.py runs it on every figure of every domain).

The figures themselves use matplotlib's constrained layout (``new_figure(layout="constrained")``), which makes room
for titles, tick labels and colour bars; this module adds what the layout engine does not decide.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def integer_ticks(ax) -> None:
    """Ticks on whole numbers only, on both axes (a grid's cells, not 2.5, 5.0, ...)."""
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))


def shared_limits(arrays: Sequence[np.ndarray]) -> tuple[float, float]:
    """(vmin, vmax) over every finite value of ``arrays``: one colour scale for panels that are compared."""
    values = np.concatenate([np.asarray(a, np.float64).ravel() for a in arrays])
    values = values[np.isfinite(values)]
    if values.size == 0:
        return 0.0, 1.0
    lo, hi = float(values.min()), float(values.max())
    return (lo, hi) if hi > lo else (lo - 0.5, hi + 0.5)


def shared_colorbar(fig, image, axes, label: str):
    """One colour bar for ``axes`` (panels drawn with the same vmin and vmax), labelled with what the colour is."""
    bar = fig.colorbar(image, ax=list(np.ravel(axes)), shrink=0.9)
    bar.set_label(label)
    return bar


def _drawn_texts(fig) -> list:
    """The pieces of text the figure draws: titles, labels, legends, annotations and the tick labels of the ticks
    that are drawn (``Axis`` keeps spare tick objects outside the view, never drawn)."""
    from matplotlib.text import Text

    ticks = set()
    spare = set()
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            drawn = axis._update_ticks()  # noqa: SLF001 - the ticks draw() draws (no public accessor)
            ids = {id(label) for t in drawn for label in (t.label1, t.label2)}
            ticks |= ids
            spare |= {id(label) for t in axis.get_major_ticks() + axis.get_minor_ticks()
                      for label in (t.label1, t.label2)} - ids
    out = []
    for text in fig.findobj(Text):
        if id(text) in spare or not text.get_visible() or not text.get_text().strip():
            continue
        if not all(a.get_visible() for a in _ancestors(text)):
            continue
        out.append(text)
    return out


def _ancestors(artist) -> list:
    """The axes (if any) an artist belongs to; a text of an invisible axes is not drawn."""
    return [artist.axes] if getattr(artist, "axes", None) is not None else []


def overlapping_texts(fig, min_overlap_px: float = 1.0) -> list[tuple[str, str]]:
    """Pairs of drawn texts whose boxes on the rendered canvas overlap by more than ``min_overlap_px`` in both
    directions (after a draw, so the layout engine has placed everything)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in _drawn_texts(fig)]
    found = []
    for i, (a, ba) in enumerate(boxes):
        for b, bb in boxes[i + 1:]:
            dx = min(ba.x1, bb.x1) - max(ba.x0, bb.x0)
            dy = min(ba.y1, bb.y1) - max(ba.y0, bb.y0)
            if dx > min_overlap_px and dy > min_overlap_px:
                found.append((a, b))
    return found
