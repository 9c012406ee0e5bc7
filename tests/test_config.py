"""Configs compose, validate, and bad input stops with one clear line (exit code 2)."""

from __future__ import annotations

import dataclasses
import os

import pytest
from hydra import compose, initialize_config_dir

from jaxal import config
from jaxal.cli import CONFIG_DIR
from tests.conftest import run_cli, tiny_grid_dict

DOMAINS = sorted(f[:-5] for f in os.listdir(os.path.join(CONFIG_DIR, "domain")) if f.endswith(".yaml"))
EXPERIMENTS = sorted(f[:-5] for f in os.listdir(os.path.join(CONFIG_DIR, "experiment")) if f.endswith(".yaml"))


@pytest.mark.parametrize("domain", DOMAINS)
def test_config__every_domain_composes_and_validates(domain):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"domain={domain}"])
    settings = config.load(cfg)
    assert settings.domain.name == domain
    hash(settings)  # Static settings must be hashable (jit static arguments, cache keys)


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_config__every_experiment_composes_with_the_grid(experiment):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=["domain=grid3d2d", f"experiment={experiment}"])
    settings = config.load(cfg)
    assert settings.experiment.name in ("tables", experiment)


def test_config__hypers_hold_the_traced_values():
    s = config.load(tiny_grid_dict())
    dyn = config.hypers(s)
    assert dyn.lscde.sigma_grid.shape == (3,) and float(dyn.reirl.gamma) == pytest.approx(0.98)


@pytest.mark.parametrize(
    "key, value, fragment",
    [
        ("experiment.n_reps", 0, "experiment.n_reps"),
        ("domain.n_paired", 1, "domain.n_paired"),
        ("lscde.n_kernels", 0, "lscde.n_kernels"),
        ("lscde.sigma_grid", [1.0, -0.5], "lscde.sigma_grid"),
        ("lscde.lambda_grid", [0.0], "lscde.lambda_grid"),
        ("reirl.gamma", 1.0, "reirl.gamma"),
        ("reirl.gamma", -0.1, "reirl.gamma"),
        ("domain.goals", [[9, 9, 9]], "domain.goals"),
        ("lscde.n_folds", 30, "lscde.n_folds"),
        ("domain.horizon", 0, "domain.horizon"),
        ("mapping.expectation", "median", "mapping.expectation"),
        ("features.kind", "poly", "features.kind"),
        ("experiment.methods", ["Proposed", "Oracle"], "experiment.methods"),
        ("reirl.n_iters", "many", "reirl.n_iters"),
    ],
)
def test_config__load_rejects_bad_values(key, value, fragment):
    with pytest.raises(config.ConfigError) as err:
        config.load(tiny_grid_dict(**{key: value}))
    assert fragment in str(err.value)


def test_config__unknown_key_is_named():
    cfg = tiny_grid_dict()
    cfg["reirl"]["epsilonn"] = 0.1
    with pytest.raises(config.ConfigError, match="reirl.epsilonn"):
        config.load(cfg)


BAD_CLI = [
    (["domain=gridworld"], "domain='gridworld'"),
    (["experiment=table9"], "experiment='table9'"),
    (["experiment.n_reps=0"], "experiment.n_reps=0"),
    (["domain.n_paired=1"], "domain.n_paired=1"),
    (["lscde.n_kernels=0"], "lscde.n_kernels=0"),
    (["lscde.sigma_grid=[0.5,0]"], "lscde.sigma_grid=0"),
    (["lscde.lambda_grid=[-1]"], "lscde.lambda_grid=-1"),
    (["reirl.gamma=1.5"], "reirl.gamma=1.5"),
    (["domain.goals=[[16,1,1]]"], "domain.goals=[16, 1, 1]"),
    (["lscde.n_folds=200"], "lscde.n_folds=200"),
]


@pytest.mark.parametrize("args, fragment", BAD_CLI)
def test_cli__bad_input_exits_2_with_one_line(args, fragment, tmp_path):
    run_dir = tmp_path / "run"
    proc = run_cli(args, run_dir)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert fragment in lines[0] and "Traceback" not in proc.stderr
    produced = set(os.listdir(run_dir)) if run_dir.exists() else set()
    assert produced <= {".hydra", "jaxal.log"}, produced


@dataclasses.dataclass(frozen=True)
class _Nested:
    name: str = "x"
    goals: tuple[tuple[int, ...], ...] = ((1, 2), (3, 4))


@dataclasses.dataclass(frozen=True)
class _Unholdable:
    weights: set = dataclasses.field(default_factory=set)


def test_config__nested_tuple_fields_hold_lists_of_lists():
    """A Config may declare tuple[tuple[int, ...], ...]: a YAML list of lists, frozen to tuples, each item checked."""
    assert config._freeze(_Nested, {"goals": [[5, 6], [7, 8, 9]]}, "domain").goals == ((5, 6), (7, 8, 9))
    assert config._freeze(_Nested, None, "domain").goals == ((1, 2), (3, 4))
    for bad in ([[5, "a"]], [5, 6], [[1.5]], [[True]]):
        with pytest.raises(config.ConfigError) as err:
            config._freeze(_Nested, {"goals": bad}, "domain")
        assert str(err.value) == f"invalid config: domain.goals={bad!r}: a list of lists of integers"


def test_config__an_unholdable_field_type_is_named_not_the_users_value():
    with pytest.raises(config.ConfigError) as err:
        config._freeze(_Unholdable, None, "domain")
    msg = str(err.value)
    assert msg.startswith("invalid config: domain.weights=\"<class 'set'>\": _Unholdable declares a field type")
    assert "supported: bool, int, float, str" in msg and "\n" not in msg
