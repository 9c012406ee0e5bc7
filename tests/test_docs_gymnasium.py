"""docs/gymnasium.md's Python blocks run as written, in order, as one script (the page's worked example included)."""

from __future__ import annotations

import os
import re

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from jaxal.core import metrics  # noqa: E402

PAGE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "gymnasium.md")


def python_blocks(path: str) -> list[str]:
    with open(path, encoding="utf-8") as fh:
        return re.findall(r"^```python\n(.*?)^```", fh.read(), flags=re.S | re.M)


def test_gymnasium_page__runs_and_the_learner_reaches_the_experts_goal(capsys):
    blocks = python_blocks(PAGE)
    assert len(blocks) >= 2  # reading an environment, then the learner through jaxal.apprenticeship
    namespace: dict = {"__name__": "__docs__"}
    exec(compile("\n".join(blocks), PAGE, "exec"), namespace)  # noqa: S102 - the page's own code
    res, learner, goal, best = (namespace[k] for k in ("res", "learner", "goal", "best"))
    assert learner.prob is not None and learner.prob.shape == (16, 4, 3)  # the slippery lake, stochastic
    assert int(res.goal) == goal == 15
    rates = [float(metrics.success_probability(learner.next_state, learner.prob, p, learner.initial, goal, 100))
             for p in (res.policy, best.policy)]
    # What the page says it prints: "learned 0.73, optimal 0.74".
    np.testing.assert_allclose(rates, [0.73, 0.74], atol=0.005)
    out = capsys.readouterr().out
    assert "learned 0.73" in out and "optimal 0.74" in out
