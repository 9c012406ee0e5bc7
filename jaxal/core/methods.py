"""The methods of the paper's tables (sec. IV-C), in their row order, as one table: what each maps the
demonstrations with, in which expectation mode, or which agent-space baseline it is. The batch
(``jaxal.experiment``), the stages (``jaxal.core.pipeline``) and the public API (its short names ``lscde``,
``linear``) all read it.

Imports nothing heavy: the config's rules read the names at start-up.
"""

from __future__ import annotations

from typing import NamedTuple


class Method(NamedTuple):
    """One row of the tables.

    mapping: ``"lscde"`` (the proposed method), ``"linear"`` (the linear-regression baseline) or None (an
      agent-space baseline: no mapping).
    expectation: the expectation mode of eq. 7 (``"mean"``, ``"density"``), or None: the run's
      (``mapping.expectation``).
    bandwidth: ``"per_dim"``: the per-dimension widths, or None: the run's (``lscde.bandwidth``).
    baseline: ``"optimal"`` / ``"random"``: the agent-space demonstrations' own feature expectation, or None.
    coupled: the LSCDE mapping is fitted on the paired samples plus the weighted pairs of a coupling of unpaired
      samples (``jaxal.core.coupling``, section ``alignment``; beyond the paper, docs/alignment.md).
    """

    mapping: str | None
    expectation: str | None = None
    bandwidth: str | None = None
    baseline: str | None = None
    coupled: bool = False


# Algorithm 1 (eq. 7 as written, with the closed-form density expectation, with per-dimension widths), the
# linear-regression mapping, and the two agent-space baselines.
TABLE: dict[str, Method] = {
    "Proposed": Method("lscde"),
    "Proposed (density)": Method("lscde", expectation="density"),
    "Proposed (per-dim)": Method("lscde", bandwidth="per_dim"),
    "LinearRegression": Method("linear", expectation="mean"),
    "Optimal": Method(None, baseline="optimal"),
    "Random": Method(None, baseline="random"),
    # Beyond the paper: Proposed on the paired samples plus the coupled unpaired ones (docs/alignment.md).
    "Proposed (OT)": Method("lscde", coupled=True),
}
NAMES = tuple(TABLE)
# The rows a run has when experiment.methods is not set: the paper's (a coupled row needs unpaired samples).
DEFAULT = tuple(n for n, row in TABLE.items() if not row.coupled)
# The public API's names for its mappings (``jaxal.apprenticeship(mapping=...)``).
ALIASES = {"lscde": "Proposed", "linear": "LinearRegression"}


def lookup(name: str) -> Method:
    """The row of a method name of the tables, or of an API alias (``ALIASES``); ValueError for another name."""
    row = TABLE.get(ALIASES.get(name, name))
    if row is None:
        raise ValueError(f"method {name!r} is not one of {list(NAMES)} (or {list(ALIASES)})")
    return row


def uses(names, **match) -> bool:
    """Whether any method of ``names`` has the given fields, e.g. ``uses(methods, baseline="optimal")``."""
    return any(all(getattr(TABLE[n], k) == v for k, v in match.items()) for n in names)
