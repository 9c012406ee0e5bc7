"""One results.json schema for every domain: the three built-in domains run at tiny sizes write the same keys.

The domains run as ``python -m jaxal.reproduce --quick`` runs them (one process, the tiny overrides of
reproduce.PARTS, which are the pipeline tests' tiny sizes), figures off and two methods (the schema does not
depend on them; fewer methods compile faster).
"""

from __future__ import annotations

import json
import math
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
def run_dirs(tmp_path_factory):
    out = tmp_path_factory.mktemp("schema")
    env = dict(os.environ, JAX_PLATFORMS="cpu", HYDRA_FULL_ERROR="0")
    cmd = [sys.executable, "-m", "jaxal.reproduce", "--quick", "--only", ",".join(PARTS), "--out", str(out),
           "experiment.figures=false", f"experiment.methods=[{','.join(METHODS)}]"]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (root,) = [os.path.join(out, d) for d in os.listdir(out)]
    return {part: os.path.join(root, part) for part in PARTS}


@pytest.fixture(scope="module")
def results(run_dirs):
    loaded = {}
    for part, folder in run_dirs.items():
        with open(os.path.join(folder, "results.json")) as fh:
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


def test_results_schema__every_domain_validates_against_the_shipped_schema(results):
    import jsonschema

    from jaxal import artifacts

    validator = jsonschema.Draft202012Validator(artifacts.results_schema())
    for part, res in results.items():
        errors = [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in validator.iter_errors(res)]
        assert not errors, (part, errors[:5])
    # ... and it can fail: a missing key, another axis order, a malformed commit, an unknown top-level key
    res = results["grid"]
    for broken in ({k: v for k, v in res.items() if k != "artifacts"},
                   {**res, "batch_axes": res["batch_axes"][::-1]},
                   {**res, "environment": {**res["environment"], "git_commit": "HEAD"}},
                   {**res, "notes": "x"},
                   {**res, "per_repetition": {"c": {"m": {"x": ["0.5"]}}}}):
        assert not validator.is_valid(broken)


def test_results_schema__records_the_versions_the_commit_and_the_schema_version(results):
    import jaxlib
    import numpy as np

    import jaxal
    from jaxal import runner

    head = subprocess.run(["git", "-C", REPO, "rev-parse", "HEAD"], capture_output=True, text=True)
    for part, res in results.items():
        env = res["environment"]
        assert res["schema_version"] == runner.SCHEMA_VERSION, part
        assert (env["jaxal"], env["numpy"], env["jaxlib"]) == (jaxal.__version__, np.__version__,
                                                                jaxlib.__version__), part
        assert env["domain_package"] == {"name": "jaxal", "version": jaxal.__version__}, part  # a built-in domain
        if head.returncode == 0:  # a source checkout: its commit (None in an installed package)
            assert env["git_commit"] == head.stdout.strip() and isinstance(env["git_dirty"], bool), part


def test_load_run__round_trips_every_domain(run_dirs, results):
    """load_run gives back results.json's per-repetition values in the batch layout, and artifacts.npz holds
    theta, R_hat (theta^T psi over the agent's states or lattice), the greedy policy and the LSCDE models."""
    import numpy as np

    from jaxal import config, load_run, registry

    for part, folder in run_dirs.items():
        run, res = load_run(folder), results[part]
        shape = tuple(res["batch_shape"])
        n_c, n_m, n_s, n_r = shape
        assert [len(run.coords[a]) for a in run.axes] == list(shape), part
        for cond_i in range(n_c):
            for si in range(n_s):
                label = res["conditions"][cond_i * n_s + si]
                for mi, method in enumerate(res["methods"]):
                    for name, values in res["per_repetition"][label][method].items():
                        want = np.asarray([np.nan if v is None else v for v in values], np.float64)
                        np.testing.assert_array_equal(run.metrics[name][cond_i, mi, si], want,
                                                      err_msg=f"{part} {label} {method} {name}")
        art = run.artifacts
        assert set(art) == set(res["artifacts"]["arrays"]), part
        for name, a in art.items():
            assert list(a.shape) == res["artifacts"]["arrays"][name]["shape"], (part, name)
            assert len(run.artifact_axes[name]) == a.ndim, (part, name)
        theta, r_hat = art["theta_raw"], art["R_hat"]
        assert theta.shape[:4] == shape and r_hat.shape[:4] == shape and np.all(np.isfinite(r_hat)), part
        # theta is saved as its unit direction (the result of every run), theta_raw as learned
        norm = np.linalg.norm(theta.astype(np.float64), axis=-1, keepdims=True)
        np.testing.assert_allclose(art["theta"], np.where(norm > 0, theta / np.where(norm > 0, norm, 1), 0),
                                   rtol=1e-6, atol=1e-7)
        peak = np.max(np.abs(r_hat.astype(np.float64)), axis=-1, keepdims=True)
        np.testing.assert_allclose(art["R_hat_normalised"], np.where(peak > 0, r_hat / np.where(peak > 0, peak, 1), 0),
                                   rtol=1e-6, atol=1e-7)
        s = config.load(run.settings)
        domain = registry.get(s.domain.name).build(s)
        if part == "grid":  # R_hat over the agent's states: theta^T psi
            psi = np.asarray(domain.params.psi_table, np.float64)
            np.testing.assert_allclose(r_hat, theta.astype(np.float64) @ psi.T, rtol=1e-5, atol=1e-6)
        elif part == "linkarms":  # one-hot features: R_hat is theta itself
            np.testing.assert_array_equal(r_hat, theta)
        else:  # the pendulum's reward lattice
            from jaxal.domains.mc2pendulum import lattice_rewards

            np.testing.assert_allclose(r_hat, np.asarray(lattice_rewards(domain.params, theta)), rtol=1e-5,
                                       atol=1e-6)
        if part != "mc2pendulum":
            policy = art["greedy_policy"]
            table = domain.params.agent.next_state if part == "grid" else domain.params.agent.table
            n_states = np.asarray(table).shape
            assert policy.shape == shape + (n_states[0],) and np.issubdtype(policy.dtype, np.integer), part
            assert policy.min() >= 0 and policy.max() < n_states[1], part
        else:
            assert "greedy_policy" not in art and {"dpg_actor_theta", "dpg_critic_w", "dpg_critic_v"} <= set(art)
        # one LSCDE model per sweep point and repetition; sigma and lambda as results.json's lscde records them
        assert art["model_alpha"].shape[:2] == (n_s, n_r) and np.all(art["model_alpha"] >= 0), part
        np.testing.assert_allclose(art["model_sigma"], np.asarray(res["lscde"]["sigma"]), rtol=1e-6)
        np.testing.assert_allclose(art["model_lambda"], np.asarray(res["lscde"]["lambda"]), rtol=1e-6)
        assert art["model_u"].shape[:3] == art["model_alpha"].shape, part


def test_per_repetition_csv__every_domain_holds_results_json_values(run_dirs, results):
    import csv

    from jaxal import report

    for part, folder in run_dirs.items():
        res = results[part]
        with open(os.path.join(folder, report.PER_REPETITION_NAME), newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert tuple(rows[0]) == report.PER_REPETITION_HEADER, part
        n_metrics = len(next(iter(next(iter(res["per_repetition"].values())).values())))
        n_s, n_r = res["batch_shape"][2:]
        combos = {(r["condition"], r["method"]) for r in rows}
        assert len(rows) == len(combos) * n_s * n_r * n_metrics, part
        for r in rows:
            ci = res["batch_coords"]["condition"].index(r["condition"])
            si = res["batch_coords"]["sweep"].index(int(r["n_paired"]))
            label = res["conditions"][ci * n_s + si]
            want = res["per_repetition"][label][r["method"]][r["metric"]][int(r["repetition"])]
            got = float(r["value"])
            assert (want is None and not math.isfinite(got)) or got == float(want), (part, r)


def test_per_repetition_csv__pandas_reads_it_as_is(run_dirs):
    pd = pytest.importorskip("pandas")  # not a dependency: checked where it is installed
    frame = pd.read_csv(os.path.join(run_dirs["grid"], "per_repetition.csv"))
    assert list(frame.columns) == ["condition", "method", "n_paired", "repetition", "metric", "value"]
    assert frame["value"].dtype.kind == "f" and frame["repetition"].dtype.kind == "i"
