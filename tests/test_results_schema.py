"""One results.json schema for every domain: the three built-in domains run at tiny sizes write the same keys.

The domains run as ``python -m jaxal.reproduce --quick`` runs them (one process, the tiny overrides of
reproduce.PARTS, which are the pipeline tests' tiny sizes), figures off and two methods (the schema does not
depend on them; fewer methods compile faster).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from jaxal import reproduce
from tests.conftest import REPO

PARTS = ("grid", "linkarms", "mc2pendulum")
N_REPS = 2  # experiment.n_reps of every part's --quick overrides
METHODS = ("Proposed", "LinearRegression")  # two of the methods every domain runs: less to compile


def nesting(tree, path="per_repetition") -> set[int]:
    """The depths at which ``tree``'s nested dicts end in a leaf (a list of N_REPS numbers)."""
    if isinstance(tree, dict):
        assert tree, f"{path} is an empty dict"
        return {d + 1 for key, sub in tree.items() for d in nesting(sub, f"{path}.{key}")}
    assert isinstance(tree, list) and len(tree) == N_REPS, f"{path}: {tree!r} is not a list of {N_REPS} values"
    assert all(v is None or isinstance(v, int | float) for v in tree), f"{path}: {tree!r}"
    return {0}


def test_nesting__sees_a_shallower_or_ragged_layout():
    assert nesting({"c": {"m": {"x": [1.0, None]}}}) == {3}
    assert nesting({"c": {"m": {"x": [1.0, 2.0]}, "x": [1.0, 2.0]}}) == {2, 3}
    with pytest.raises(AssertionError):
        nesting({"c": {"m": {"x": [[1.0, 2.0]]}}})


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("schema")
    env = dict(os.environ, JAX_PLATFORMS="cpu", HYDRA_FULL_ERROR="0")
    cmd = [sys.executable, "-m", "jaxal.reproduce", "--quick", "--only", ",".join(PARTS), "--out", str(out),
           "experiment.figures=false", f"experiment.methods=[{','.join(METHODS)}]"]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (root,) = [os.path.join(out, d) for d in os.listdir(out)]
    loaded = {}
    for part in PARTS:
        with open(os.path.join(root, part, "results.json")) as fh:
            loaded[part] = json.load(fh)
    return loaded


def test_results_schema__every_domain_writes_the_same_top_level_keys(results):
    from jaxal import runner

    keys = {part: list(res) for part, res in results.items()}
    assert all(k == list(runner.RESULT_KEYS) for k in keys.values()), keys
    for key in ("batch_axes", "sweep"):
        assert len({json.dumps(res[key]) if key == "batch_axes" else json.dumps(sorted(res[key]))
                    for res in results.values()}) == 1, key
    assert len({tuple(sorted(res["timing"])) for res in results.values()}) == 1
    assert [res["domain"] for res in results.values()] == ["grid3d2d", "linkarms", "mc2pendulum"]
    # The domain's own fields: none for the tabular domains, the pendulum's learning curves and pairs.
    assert results["grid"]["domain_results"] == {} and results["linkarms"]["domain_results"] == {}
    assert {"learning_curves", "pairs", "labels"} <= set(results["mc2pendulum"]["domain_results"])


def test_results_schema__per_repetition_is_condition_method_metric_reps_in_every_domain(results):
    for part, res in results.items():
        per_rep = res["per_repetition"]
        assert nesting(per_rep) == {3}, part  # condition -> method -> metric -> [n_reps]
        assert list(per_rep) == res["conditions"], part
        for cond in per_rep.values():
            assert list(cond) == res["methods"], part
        assert res["batch_shape"][-1] == N_REPS
    # The pendulum's forward-RL metrics sit beside the batch's own, under the engine's method names.
    pend = results["mc2pendulum"]["per_repetition"]["swing-up"]["Proposed"]
    assert {"mean_steps", "success_share", "reirl_iters", "reward_upright"} <= set(pend)
    assert "success_share" not in results["grid"]["per_repetition"][results["grid"]["conditions"][0]]["Proposed"]


def test_results_schema__parts_are_the_reproduce_parts():
    assert set(PARTS) <= set(reproduce.PART_NAMES)
