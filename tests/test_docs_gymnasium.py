"""docs/gymnasium.md's Python blocks run as written, in order, as one script (the page's worked example included)."""

from __future__ import annotations

import os
import re

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from jaxal.core import metrics  # noqa: E402
from tests.test_docs import python_blocks  # noqa: E402

PAGE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "gymnasium.md")


def test_gymnasium_page__runs_and_the_learner_reaches_the_experts_goal(capsys):
    with open(PAGE, encoding="utf-8") as fh:
        text = fh.read()
    blocks = python_blocks(text)
    assert len(blocks) >= 2  # reading an environment, then the learner through jaxal.apprenticeship
    namespace: dict = {"__name__": "__docs__"}
    exec(compile("\n".join(blocks), PAGE, "exec"), namespace)  # noqa: S102 - the page's own code
    res, learner, goal, best = (namespace[k] for k in ("res", "learner", "goal", "best"))
    assert learner.prob is not None and learner.prob.shape == (16, 4, 3)  # the slippery lake, stochastic
    assert int(res.goal) == goal == 15
    rates = [float(metrics.success_probability(learner.next_state, learner.prob, p, learner.initial, goal, 100))
             for p in (res.policy, best.policy)]
    # The rates the page prints are the policies' exact success probabilities, and the page's comment states them.
    out = capsys.readouterr().out
    for name, rate in zip(("learned", "optimal"), rates, strict=True):
        assert f"{name} {round(rate, 3)}" in out, out
    claimed = re.search(r"# learned ([0-9.]+), optimal ([0-9.]+)", text)
    assert claimed is not None, "the page's comment on the printed rates"
    np.testing.assert_allclose([float(v) for v in claimed.groups()], rates, atol=0.005)
