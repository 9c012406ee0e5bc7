"""Bad input, tried systematically: every user-settable key is validated at start-up.

Each rule of the "Bad input" table of docs/reference.md gets a violating value. About 25 of them go through the real CLI
(``python -m jaxal`` in a subprocess): exit code 2, ONE line on stderr naming the key, the value and what is allowed,
no traceback, and nothing in the run directory beyond Hydra's own files. The CLI cases run a few subprocesses at a
time (one module fixture), so the whole set costs about as much as ten sequential runs. The other rules are checked
in-process through ``jaxal.config.load``. tests/test_config.py holds a further ten CLI cases; they are not repeated.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import re
import typing
from concurrent.futures import ThreadPoolExecutor

import pytest

from jaxal import config, registry
from tests.conftest import REPO, run_cli, tiny_grid_dict

# (CLI arguments, fragments that the one error line must contain: key=value, then what is allowed)
CLI_CASES = [
    (["reirl.epsilonn=0.1"], ["reirl.epsilonn='0.1'", "not a key of reirl", "epsilon"]),
    (["+lscde.sigma=0.5"], ["lscde.sigma=0.5", "not a key of lscde", "sigma_grid"]),
    (["lscde.sigma_grid=[1,"], ["invalid override 'lscde.sigma_grid=[1,'"]),
    (["reirl.n_iters=2.5"], ["reirl.n_iters=2.5", "an integer"]),
    (["experiment.x64=1"], ["experiment.x64=1", "true or false"]),
    (["experiment.seed=4294967296"], ["experiment.seed=4294967296", "[0, 4294967295]"]),
    (["experiment.methods=[Proposed,Proposed]"], ["experiment.methods=['Proposed', 'Proposed']", "no repeats"]),
    (["experiment.devices=zero"], ["experiment.devices='zero'", "'auto' or an integer >= 1"]),
    (["experiment.sweep.n_paired=[10,10]"], ["experiment.sweep.n_paired=[10, 10]", "no repeats"]),
    (["experiment.name=../x"], ["experiment.name='../x'", "file-name stem"]),
    (["lscde.sigma_grid=[1e-9,1.0]"], ["lscde.sigma_grid=1e-09", "[1e-06, 1e+06]"]),
    (["lscde.lambda_grid=[0.1,1e13]"], ["lscde.lambda_grid=10000000000000.0", "[1e-12, 1e+12]"]),
    (["lscde.score=kl"], ["lscde.score='kl'", "['nll', 'squared']"]),
    (["lscde.bandwidth=wide"], ["lscde.bandwidth='wide'", "['shared', 'per_dim']"]),
    (["lscde.per_dim_scale_range=[0.5,0]"], ["lscde.per_dim_scale_range=[0.5, 0.0]", "1e-06 <= low <= 1 <= high"]),
    (["lscde.per_dim_tol=1"], ["lscde.per_dim_tol=1.0", "(0, lscde.per_dim_step = 0.5]"]),
    (["lscde.n_folds=1"], ["lscde.n_folds=1", ">= 2"]),
    (["reirl.epsilon=-0.1"], ["reirl.epsilon=-0.1", "[0, 1e+30]"]),
    (["reirl.step_size=0"], ["reirl.step_size=0.0", "(0, 1e+30]"]),
    (["reirl.tol=0"], ["reirl.tol=0.0", "a tolerance in (0, 1]"]),
    (["vi.tol=nan"], ["vi.tol=nan", "a tolerance in (0, 1]"]),
    (["features.rbf_width=0"], ["features.rbf_width=0.0", "[1e-06, 1e+06]"]),
    (["domain.goals=[[7,7,7],[7,7,7]]"], ["domain.goals=[[7, 7, 7], [7, 7, 7]]", "no repeated goal"]),
    (["domain.agent_shape=[15,14]"], ["domain.expert_shape=[15, 15, 15]", "domain.agent_shape=[15, 14]"]),
    (["domain.expert_shape=[15,15,0]"], ["domain.expert_shape=[15, 15, 0]", "positive integers"]),
    (["domain.n_demos=0"], ["domain.n_demos=0", ">= 1"]),
    (["domain=linkarms", "domain.agent_init=[0,180,0]"], ["domain.agent_init=[0.0, 180.0, 0.0]", "allowed posture"]),
    (["domain=mc2pendulum", "domain.dpg.window=2000"], ["domain.dpg.window=2000", "at most domain.dpg.n_episodes"]),
    (["domain=mc2pendulum", "features.kind=onehot"], ["features.kind='onehot'", "rbf"]),
    (["domain=mc2pendulum", "experiment.methods=[Optimal]"], ["experiment.methods='Optimal'", "no Optimal"]),
    (["domain=mc2pendulum", "irl.solvers=[reirl,mce]"], ["irl.solvers=['reirl', 'mce']", "reirl only",
                                                         "tabular model"]),
]


def _cli_id(case) -> str:
    return " ".join(case[0])


@pytest.fixture(scope="module")
def cli_results(tmp_path_factory):
    """Every CLI case, three subprocesses at a time: {case id: (CompletedProcess, run dir)}."""
    root = tmp_path_factory.mktemp("bad_input")

    def one(i_case):
        i, (args, _) = i_case
        run_dir = root / f"run{i}"
        return _cli_id(CLI_CASES[i]), (run_cli(args, run_dir, timeout=120), run_dir)

    with ThreadPoolExecutor(max_workers=3) as pool:
        return dict(pool.map(one, enumerate(CLI_CASES)))


@pytest.mark.parametrize("args, fragments", CLI_CASES, ids=[_cli_id(c) for c in CLI_CASES])
def test_bad_input__cli_exits_2_with_one_line(cli_results, args, fragments):
    proc, run_dir = cli_results[" ".join(args)]
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert "Traceback" not in proc.stderr and "Traceback" not in proc.stdout
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("jaxal: error: "), lines[0]
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    produced = set(os.listdir(run_dir)) if run_dir.exists() else set()
    assert produced <= {".hydra", "jaxal.log"}, produced


# ---------------------------------------------------------------------------------------------------------
# In-process: the remaining rules, through jaxal.config.load


def _set(cfg: dict, key: str, value) -> dict:
    node = cfg
    *parents, last = key.split(".")
    for part in parents:
        node = node.setdefault(part, {})
    node[last] = value
    return cfg


def _config(domain: str, overrides: dict) -> dict:
    if domain == "grid3d2d":
        cfg = tiny_grid_dict()
    elif domain in ("linkarms", "frozenlake"):
        cfg = {"domain": {"name": domain}}
    else:
        cfg = {"domain": {"name": "mc2pendulum"}, "features": {"kind": "rbf"}, "lscde": {"standardize": True},
               "experiment": {"methods": ["Proposed", "LinearRegression"]}}
    for key, value in overrides.items():
        _set(cfg, key, value)
    return cfg


G, A, P, F = "grid3d2d", "linkarms", "mc2pendulum", "frozenlake"
BUILT_IN = (G, A, P, F)  # docs/reference.md documents these; a plug-in installed beside them documents its own keys
# (domain, overrides, the key the error must name)
LOAD_CASES = [
    (G, {"domain.name": "gridworld"}, "domain"),
    (G, {"domain.expert_shape": [5, 5, 5, 5], "domain.agent_shape": []}, "domain.agent_shape"),
    (G, {"domain.goals": []}, "domain.goals"),
    (G, {"domain.goals": [[3, 3]]}, "domain.goals"),
    (G, {"domain.goals": [[3, 3, True]]}, "domain.goals"),
    (G, {"domain.goals": [[0, 3, 3]]}, "domain.goals"),
    (G, {"domain.n_demos": 2.5}, "domain.n_demos"),
    (G, {"domain.horizon": -3}, "domain.horizon"),
    (G, {"experiment.n_reps": -1}, "experiment.n_reps"),
    (G, {"experiment.seed": -1}, "experiment.seed"),
    (G, {"experiment.name": ".hidden"}, "experiment.name"),
    (G, {"experiment.name": ""}, "experiment.name"),
    (G, {"experiment.methods": []}, "experiment.methods"),
    (G, {"experiment.methods": "Proposed"}, "experiment.methods"),
    (G, {"experiment.max_batch": 0}, "experiment.max_batch"),
    (G, {"experiment.max_batch": -3}, "experiment.max_batch"),
    (G, {"experiment.max_batch": 3}, "experiment.max_batch"),  # above the grid's n_reps of 2
    (G, {"experiment.repetitions": "scan"}, "experiment.repetitions"),
    (G, {"experiment.devices": "-1"}, "experiment.devices"),
    (G, {"experiment.figures": "yes"}, "experiment.figures"),
    (G, {"experiment.figure_format": "gif"}, "experiment.figure_format"),
    (G, {"experiment.sweep": {"n_paired": []}}, "experiment.sweep.n_paired"),
    (G, {"experiment.sweep": {"n_paired": [1, 10]}}, "experiment.sweep.n_paired"),
    (G, {"experiment.sweep": {"n_paired": [0, 10]}}, "experiment.sweep.n_paired"),
    (G, {"experiment.sweep": {"n_paired": [-1, 10]}, "experiment.methods": ["Proposed (OT)"],
         "alignment.kind": "fgw"}, "experiment.sweep.n_paired"),
    (G, {"experiment.sweep": {"n_paired": [10, 20]}, "lscde.n_folds": 12}, "lscde.n_folds"),
    (G, {"experiment.sweep": {"typo": [10]}}, "experiment.sweep.typo"),
    (G, {"experiment.sweep": {"n_paired": [10, 20], "n_unpaired": [-1]}, "experiment.methods": ["Proposed (OT)"],
         "alignment.kind": "fgw"}, "experiment.sweep.n_unpaired"),
    (G, {"alignment.kind": "ot"}, "alignment.kind"),
    (G, {"alignment.n_unpaired": -1}, "alignment.n_unpaired"),
    (G, {"alignment.epsilon": 0.0}, "alignment.epsilon"),
    (G, {"alignment.fused_penalty": -1.0}, "alignment.fused_penalty"),
    (G, {"alignment.top_k": 0}, "alignment.top_k"),
    (G, {"alignment.top_k": 4, "experiment.methods": ["Proposed (OT)"], "alignment.kind": "fgw",
         "experiment.sweep": {"n_paired": [10, 20], "n_unpaired": [0, 3]}}, "alignment.top_k"),
    (G, {"alignment.n_iters": 0}, "alignment.n_iters"),
    (G, {"alignment.min_iters": 60}, "alignment.min_iters"),
    (G, {"alignment.tol": 0.0}, "alignment.tol"),
    (G, {"alignment.sinkhorn_iters": 0}, "alignment.sinkhorn_iters"),
    (G, {"alignment.sinkhorn_tol": 2.0}, "alignment.sinkhorn_tol"),
    (G, {"lscde.n_kernels": 0}, "lscde.n_kernels"),
    (G, {"lscde.sigma_grid": []}, "lscde.sigma_grid"),
    (G, {"lscde.sigma_grid": [2e6]}, "lscde.sigma_grid"),
    (G, {"lscde.sigma_grid": ["nan"]}, "lscde.sigma_grid"),
    (G, {"lscde.sigma_grid": ["wide"]}, "lscde.sigma_grid[0]"),
    (G, {"lscde.sigma_grid": 0.5}, "lscde.sigma_grid"),
    (G, {"lscde.bandwidth": "per-dim"}, "lscde.bandwidth"),
    (G, {"lscde.per_dim_passes": 0}, "lscde.per_dim_passes"),
    (G, {"lscde.per_dim_step": 0.0}, "lscde.per_dim_step"),
    (G, {"lscde.per_dim_step": 7.0}, "lscde.per_dim_step"),
    (G, {"lscde.per_dim_step": "nan"}, "lscde.per_dim_step"),
    (G, {"lscde.per_dim_tol": -0.1}, "lscde.per_dim_tol"),
    (G, {"lscde.per_dim_tol": 0.6}, "lscde.per_dim_tol"),  # above the first step
    (G, {"lscde.per_dim_scale_range": []}, "lscde.per_dim_scale_range"),
    (G, {"lscde.per_dim_scale_range": [0.1]}, "lscde.per_dim_scale_range"),
    (G, {"lscde.per_dim_scale_range": [0.1, 10.0, 100.0]}, "lscde.per_dim_scale_range"),
    (G, {"lscde.per_dim_scale_range": [-1.0, 10.0]}, "lscde.per_dim_scale_range"),
    (G, {"lscde.per_dim_scale_range": [2.0, 10.0]}, "lscde.per_dim_scale_range"),  # excludes the shared optimum
    (G, {"lscde.per_dim_scale_range": [0.1, 2e6]}, "lscde.per_dim_scale_range"),
    (G, {"lscde.per_dim_scale_range": [0.1, "inf"]}, "lscde.per_dim_scale_range"),
    (G, {"lscde.per_dim_scale_range": 5.0}, "lscde.per_dim_scale_range"),
    (G, {"lscde.lambda_grid": []}, "lscde.lambda_grid"),
    (G, {"lscde.lambda_grid": [1e-13]}, "lscde.lambda_grid"),
    (G, {"lscde.lambda_grid": ["inf"]}, "lscde.lambda_grid"),
    (G, {"lscde.cv_mask_heldout_centres": 1}, "lscde.cv_mask_heldout_centres"),
    (G, {"lscde.standardize": "no"}, "lscde.standardize"),
    (G, {"reirl.gamma": 1.0}, "reirl.gamma"),
    (G, {"reirl.gamma": "nan"}, "reirl.gamma"),
    (G, {"reirl.epsilon": "inf"}, "reirl.epsilon"),
    (G, {"reirl.epsilon": 1e31}, "reirl.epsilon"),
    (G, {"reirl.n_samples": 0}, "reirl.n_samples"),
    (G, {"reirl.n_iters": 0}, "reirl.n_iters"),
    (G, {"reirl.step_size": 1e39}, "reirl.step_size"),
    (G, {"reirl.step_size": -1.0}, "reirl.step_size"),
    (G, {"reirl.max_backtracks": -1}, "reirl.max_backtracks"),
    (G, {"reirl.max_backtracks": 61}, "reirl.max_backtracks"),
    (G, {"reirl.ladder_chunk": 0}, "reirl.ladder_chunk"),
    (G, {"reirl.ladder_chunk": 62}, "reirl.ladder_chunk"),
    (G, {"irl.solvers": ["maxent"]}, "irl.solvers"),
    (G, {"irl.solvers": []}, "irl.solvers"),
    (G, {"irl.solvers": ["mce", "mce"]}, "irl.solvers"),
    (G, {"irl.mce_n_iters": 0}, "irl.mce_n_iters"),
    (G, {"irl.mce_tol": 0.0}, "irl.mce_tol"),
    (G, {"irl.mce_learning_rate": 0.0}, "irl.mce_learning_rate"),
    (G, {"irl.mce_optimizer": "lbfgs"}, "irl.mce_optimizer"),
    (G, {"irl.mce_direction_tol": -1e-3}, "irl.mce_direction_tol"),
    (G, {"irl.mce_penalty": "l3"}, "irl.mce_penalty"),
    (G, {"mapping.expectation": "mode"}, "mapping.expectation"),
    (G, {"mapping.typo": 1}, "mapping.typo"),
    (G, {"features.kind": "poly"}, "features.kind"),
    (G, {"features.rbf_width": 1e7}, "features.rbf_width"),
    (G, {"vi.n_sweeps": 0}, "vi.n_sweeps"),
    (G, {"vi.tol": -1e-6}, "vi.tol"),
    (G, {"vi.tol": 2.0}, "vi.tol"),
    (G, {"vi.tol": "small"}, "vi.tol"),
    (G, {"reirl.tol": "nan"}, "reirl.tol"),
    (G, {"reirl.tol": "inf"}, "reirl.tol"),
    (G, {"reirl.direction_tol": 0.0}, "reirl.direction_tol"),
    (G, {"reirl.direction_tol": -1.0}, "reirl.direction_tol"),
    (G, {"reirl.window": 0}, "reirl.window"),
    (G, {"reirl.accelerate": "fast"}, "reirl.accelerate"),
    (G, {"reirl.until_converged": 2}, "reirl.until_converged"),
    (G, {"reirl.batch_layout": "rows"}, "reirl.batch_layout"),
    (G, {"solver": {"x": 1}}, "solver"),
    (A, {"domain.n_paired": 49}, "domain.n_paired"),
    (A, {"experiment.sweep": {"n_paired": [10, 49]}}, "experiment.sweep.n_paired"),
    (A, {"domain.expert_goals": []}, "domain.expert_goals"),
    (A, {"domain.expert_goals": [[90, 80], [45, 90]]}, "domain.expert_goals"),
    (A, {"domain.agent_goals": [[90, 90, 90]]}, "domain.agent_goals"),
    (A, {"domain.agent_goals": [[90, 90], None]}, "domain.agent_goals"),
    (A, {"domain.agent_init": [0, 0]}, "domain.agent_init"),
    (A, {"domain.eval_steps": 0}, "domain.eval_steps"),
    (A, {"domain.visit_counts": 0}, "domain.visit_counts"),
    (A, {"domain.horizon": 0}, "domain.horizon"),
    (P, {"domain.horizon": 1}, "domain.horizon"),
    (P, {"domain.n_paired": 1}, "domain.n_paired"),
    (P, {"domain.pairs": "each"}, "domain.pairs"),
    (P, {"domain.explore_policy": "foo"}, "domain.explore_policy"),
    (P, {"domain.explore_pump_sd": -1.0}, "domain.explore_pump_sd"),
    (P, {"domain.explore_sigma": 0.0}, "domain.explore_sigma"),
    (P, {"domain.explore_corr": 1.0}, "domain.explore_corr"),
    (P, {"domain.explore_candidates": 0}, "domain.explore_candidates"),
    (P, {"domain.explore_max_steps": 0}, "domain.explore_max_steps"),
    (P, {"domain.explore_select": "best"}, "domain.explore_select"),
    (P, {"domain.reirl_start": "upright"}, "domain.reirl_start"),
    (P, {"domain.upright_tol": 4.0}, "domain.upright_tol"),
    (P, {"domain.lattice": 1}, "domain.lattice"),
    (P, {"domain.dpg": {"n_episodes": 0}}, "domain.dpg.n_episodes"),
    (P, {"domain.dpg": {"max_steps": 0}}, "domain.dpg.max_steps"),
    (P, {"domain.dpg": {"chunk": 0}}, "domain.dpg.chunk"),
    (P, {"domain.dpg": {"window": 0}}, "domain.dpg.window"),
    (P, {"domain.dpg": {"n_episodes": 10, "window": 11}}, "domain.dpg.window"),
    (P, {"domain.dpg": {"sigma_b": -1.0}}, "domain.dpg.sigma_b"),
    (P, {"domain.dpg": {"a_theta": 1e31}}, "domain.dpg.a_theta"),
    (P, {"domain.dpg": {"a_w": "inf"}}, "domain.dpg.a_w"),
    (P, {"domain.dpg": {"a_v": -0.1}}, "domain.dpg.a_v"),
    (P, {"domain.dpg": {"gamma": 1.0}}, "domain.dpg.gamma"),
    (P, {"domain.dpg": {"threshold": 0.0}}, "domain.dpg.threshold"),
    (P, {"domain.dpg": {"project_actor": "off"}}, "domain.dpg.project_actor"),
    (P, {"domain.dpg": {"reward_norm": "minmax"}}, "domain.dpg.reward_norm"),
    (P, {"domain.dpg": {"eval_starts": 0}}, "domain.dpg.eval_starts"),
    (P, {"domain.dpg": {"typo": 1}}, "domain.dpg.typo"),
    (P, {"experiment.sweep": {"n_paired": [10, 20]}}, "experiment.sweep.n_paired"),
    (F, {"domain.map_name": "16x16"}, "domain.map_name"),
    (F, {"domain.expert_cell_m": 0.0}, "domain.expert_cell_m"),
    (F, {"domain.expert_angle_deg": float("nan")}, "domain.expert_angle_deg"),
    (F, {"domain.eval_steps": 0}, "domain.eval_steps"),
    (F, {"domain.goals": [[2, 3]]}, "domain.goals"),  # a hole of the 8x8 map
]


@pytest.mark.parametrize("domain, overrides, key", LOAD_CASES, ids=[f"{d}:{k}:{o}" for d, o, k in LOAD_CASES])
def test_bad_input__load_rejects_and_names_the_key(domain, overrides, key):
    with pytest.raises(config.ConfigError) as err:
        config.load(_config(domain, overrides))
    assert err.value.key == key, str(err.value)
    assert str(err.value).startswith(f"invalid config: {key}=") and err.value.allowed, str(err.value)


@pytest.mark.parametrize(
    "domain, overrides",
    [
        (G, {"lscde.sigma_grid": [1e-6, 1e6], "lscde.per_dim_scale_range": [1.0, 1.0],
             "lscde.lambda_grid": [1e-12, 1e12], "features.rbf_width": 1e-6}),
        (G, {"lscde.sigma_grid": [1e-6, 1e6], "lscde.per_dim_scale_range": [1e-6, 1e6]}),  # widths clipped to the range
        (G, {"lscde.per_dim_passes": 1, "lscde.per_dim_step": 6.0, "lscde.per_dim_tol": 6.0}),
        (G, {"experiment.seed": 2**32 - 1, "reirl.gamma": 0.0, "reirl.epsilon": 0.0, "reirl.max_backtracks": 0}),
        (G, {"lscde.n_folds": 20, "domain.n_paired": 20}),
        (G, {"reirl.tol": 1.0, "reirl.direction_tol": 1e-30, "vi.tol": 1e-30, "reirl.window": 1}),
        (G, {"experiment.name": "my-run_1.b", "experiment.devices": "auto"}),
        (G, {"experiment.max_batch": 2}),  # = n_reps: one chunk
        (A, {"domain.expert_goals": [[90, 90], [0, 22.5]], "domain.agent_goals": [None, None]}),
        (P, {"domain.dpg": {"n_episodes": 10, "window": 10, "sigma_b": 0.0}}),
    ],
)
def test_bad_input__boundary_values_are_accepted(domain, overrides):
    config.load(_config(domain, overrides))


def test_bad_input__more_kernels_than_paired_samples_is_capped_not_rejected():
    """Decided (docs/reference.md "Bad input"): b = min(n_kernels, n_c), as docs/design.md 3.1 and Table III (100
    kernels for 10..200 samples) need; the run records the kernels it used (results.json ``lscde.n_kernels``)."""
    s = config.load(_config(G, {"lscde.n_kernels": 500, "domain.n_paired": 20}))
    assert s.lscde.n_kernels == 500  # accepted as given; the repetition uses min(500, 20) kernels


# ---------------------------------------------------------------------------------------------------------
# The reference table (docs/reference.md) covers every user-settable key, and every key it lists is tried above


def _leaf_keys(cls, prefix: str) -> set[str]:
    keys = set()
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            keys |= _leaf_keys(hints[f.name], f"{prefix}.{f.name}")
        else:
            keys.add(f"{prefix}.{f.name}")
    return keys


def _reference_keys() -> set[str]:
    """The keys of docs/reference.md's "Bad input" table (the reference the README links to)."""
    text = open(os.path.join(REPO, "docs", "reference.md")).read()
    section = text.split("## Bad input", 1)[1].split("\n## ", 1)[0]
    keys = set()
    for line in section.splitlines():
        if line.startswith("| `"):
            keys |= set(re.findall(r"`([a-z_0-9.]+)`", line.split("|")[1]))
    return keys


def test_bad_input__reference_table_lists_every_settable_key():
    settable = set()
    for section, cls in config.SECTIONS.items():
        settable |= _leaf_keys(cls, section)
    for name in BUILT_IN:
        settable |= _leaf_keys(registry.get(name).Config, "domain")
    missing = settable - _reference_keys()
    assert not missing, f"docs/reference.md 'Bad input' table lacks {sorted(missing)}"


def test_bad_input__every_rule_key_is_tried():
    tried = {k for _, _, k in LOAD_CASES} | {"domain.name"}  # domain.name: the case named "domain"
    tried |= {fragments[0].split("=")[0].split("'")[-1] for _, fragments in CLI_CASES}
    tried |= {"experiment", "domain.n_paired", "lscde.n_kernels", "reirl.gamma"}  # CLI cases of tests/test_config.py
    # Booleans share one rule (true or false), tried on several of them above.
    untried = {k for k in _reference_keys() - tried if not _is_bool_key(k)}
    assert not untried, f"docs/reference.md rules never tried: {sorted(untried)}"


def _is_bool_key(key: str) -> bool:
    section, *rest = key.split(".")
    if section == "domain":
        classes = [registry.get(n).Config for n in BUILT_IN]
    else:
        classes = [config.SECTIONS[section]]
    for cls in classes:
        hint = cls
        for part in rest:
            hint = typing.get_type_hints(hint).get(part) if dataclasses.is_dataclass(hint) else None
        if hint is bool:
            return True
    return False


def test_bad_input__load_never_mutates_its_input():
    cfg = _config(G, {"reirl.gamma": 2.0})
    before = copy.deepcopy(cfg)
    with pytest.raises(config.ConfigError):
        config.load(cfg)
    assert cfg == before


@pytest.mark.parametrize("kwargs", [{"tol": 0.0}, {"tol": float("nan")}, {"direction_tol": -1e-3}])
def test_bad_input__api_reirl_rejects_a_bad_tolerance(kwargs):
    import numpy as np

    import jaxal

    with pytest.raises(config.ConfigError, match=f"reirl.{next(iter(kwargs))}="):
        jaxal.reirl(np.ones(3, np.float32), np.ones((4, 3), np.float32), config=jaxal.REIRLConfig(**kwargs))


@pytest.mark.parametrize("tol", [0.0, -1.0, float("inf")])
def test_bad_input__api_value_iteration_rejects_a_bad_tolerance(tol):
    import numpy as np

    import jaxal

    with pytest.raises(ValueError, match="tol="):
        jaxal.value_iteration(np.zeros((2, 1), np.int32), np.ones(2, np.float32), tol=tol)
