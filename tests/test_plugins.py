"""Domains as plug-ins: the registry (entry-point group ``jaxal.domains``) and the example plug-in package
(examples/jaxal-example-domain), installed into a temporary folder and run by name through the CLI.

The example is installed with ``pip install --no-deps --no-build-isolation --target <tmp>`` from a copy (the build
writes build/ and *.egg-info next to its sources) and found through PYTHONPATH: the shared environment is never
touched. setuptools >= 77 (pyproject's build requirement) is in the test extras.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
from importlib import metadata

import pytest

from jaxal import config, registry
from jaxal.domains import grid3d2d, linkarms
from jaxal.domains.base import DomainSpec
from tests.conftest import REPO

EXAMPLE = os.path.join(REPO, "examples", "jaxal-example-domain")
BUILT_IN = ("grid3d2d", "linkarms", "mc2pendulum", "frozenlake")
# Small sizes: two conditions x two methods x two repetitions on a 9-state corridor (figures on: it draws none).
SMALL = ["experiment.n_reps=2", "experiment.methods=[Proposed,Random]",
         "lscde.sigma_grid=[0.3,1.0,3.0]", "lscde.lambda_grid=[0.01,0.1]", "reirl.n_samples=50", "reirl.n_iters=40",
         "vi.n_sweeps=100"]


# ---------------------------------------------------------------------------------------------------------
# The registry


def test_registry__the_built_ins_are_the_entry_points_of_pyproject():
    with open(os.path.join(REPO, "pyproject.toml"), "rb") as fh:
        table = tomllib.load(fh)["project"]["entry-points"][registry.GROUP]
    assert registry.GROUP == "jaxal.domains"
    assert table == {name: f"jaxal.domains.{name}:SPEC" for name in BUILT_IN}
    found = registry.entry_points()
    for name, value in table.items():
        assert [ep.value for ep in found[name]] == [value]
    assert set(BUILT_IN) <= set(registry.names()) and registry.names() == sorted(registry.names())


@pytest.mark.parametrize("module", [grid3d2d, linkarms])
def test_registry__get_returns_the_modules_spec(module):
    spec = registry.get(module.SPEC.name)
    assert spec is module.SPEC and isinstance(spec, DomainSpec)
    assert spec.Config is module.Config and spec.Config().name == spec.name
    assert (spec.validate, spec.build, spec.tables, spec.figures) == (module.validate, module.build, module.tables,
                                                                     module.figures)
    assert spec.forward_rl is None and spec.config_dir is None  # value iteration in evaluate; YAML in configs/
    assert config.domain_module(spec.name) is spec


def test_registry__an_unknown_name_lists_the_registered_ones():
    with pytest.raises(config.ConfigError) as err:
        registry.get("gridworld")
    assert err.value.key == "domain" and err.value.value == "gridworld"
    assert str(err.value) == f"invalid config: domain='gridworld': allowed: {', '.join(registry.names())}"
    with pytest.raises(config.ConfigError) as err:
        config.load({"domain": {"name": "gridworld"}})
    assert str(err.value).endswith("allowed: " + ", ".join(registry.names()))


@pytest.fixture
def fake_entry_points(monkeypatch):
    """Replace the installed metadata by the given entry points (the registry's cache cleared around it)."""

    def install(*eps):
        monkeypatch.setattr(registry.metadata, "entry_points", lambda group: [e for e in eps if e.group == group])
        registry.entry_points.cache_clear()

    yield install
    registry.entry_points.cache_clear()


def test_registry__two_packages_claiming_one_name_is_an_error(fake_entry_points):
    ep = metadata.EntryPoint
    fake_entry_points(ep("grid3d2d", "jaxal.domains.grid3d2d:SPEC", registry.GROUP),
                      ep("grid3d2d", "other_package.grid:SPEC", registry.GROUP))
    with pytest.raises(config.ConfigError, match="registered more than once: jaxal.domains.grid3d2d:SPEC"):
        registry.get("grid3d2d")


def test_registry__a_checkout_without_metadata_reads_its_pyproject(fake_entry_points):
    fake_entry_points()  # nothing installed: the checkout's own table
    assert registry.names() == sorted(BUILT_IN)
    assert registry.get("grid3d2d") is grid3d2d.SPEC


def test_registry__names_and_bad_input_import_no_domain():
    code = ("import sys\nfrom jaxal import config, registry\nassert 'grid3d2d' in registry.names()\n"
            "try:\n    config.load({'domain': {'name': 'grid3d2d'}, 'reirl': {'gamma': 2.0}})\n"
            "except config.ConfigError as err:\n    print(err)\n"
            "print(sorted(m for m in sys.modules if m == 'jax' or m.startswith('jaxal.domains')))\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.splitlines() == ["invalid config: reirl.gamma=2.0: a discount rate in [0, 1)", "[]"]


# Two specs the CLI test below registers under fake entry points (the grid's functions, other names).
NO_YAML = grid3d2d.SPEC._replace(name="noyaml")
WITH_YAML = grid3d2d.SPEC._replace(name="withyaml", config_dir="pkg://some_package.configs")


def test_cli__a_plugins_config_dir_goes_on_the_search_path_and_no_dir_means_its_defaults(fake_entry_points):
    from hydra.core.config_store import ConfigStore

    from jaxal import cli

    ep = metadata.EntryPoint
    fake_entry_points(*(ep(n, f"jaxal.domains.{n}:SPEC", registry.GROUP) for n in BUILT_IN),
                      ep("noyaml", "tests.test_plugins:NO_YAML", registry.GROUP),
                      ep("withyaml", "tests.test_plugins:WITH_YAML", registry.GROUP))
    assert cli.add_domain_configs(["grid3d2d", "noyaml", "withyaml", "withyaml"]) == ["pkg://some_package.configs"]
    assert cli.DomainConfigs.paths == ("pkg://some_package.configs",)
    node = ConfigStore.instance().repo["domain"]["noyaml.yaml"]
    assert node.node == {"domain": {"name": "noyaml"}} and node.package == "_global_"
    assert "grid3d2d.yaml" not in ConfigStore.instance().repo.get("domain", {})  # a built-in keeps its own YAML
    assert cli.add_domain_configs(["grid3d2d"]) == [] and cli.DomainConfigs.paths == ()


# ---------------------------------------------------------------------------------------------------------
# The example plug-in, installed into a temporary folder


@pytest.fixture(scope="module")
def plugin_site(tmp_path_factory) -> str:
    src = tmp_path_factory.mktemp("example") / "jaxal-example-domain"
    shutil.copytree(EXAMPLE, src, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "build", "*.egg-info"))
    site = tmp_path_factory.mktemp("site")
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
                           "-q", "--target", str(site), str(src)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return str(site)


def _jaxal(site: str, args: list[str], run_dir) -> subprocess.CompletedProcess:
    env = dict(os.environ, JAX_PLATFORMS="cpu", HYDRA_FULL_ERROR="0", PYTHONPATH=site)
    cmd = [sys.executable, "-m", "jaxal", *args, f"hydra.run.dir={run_dir}"]
    return subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)


def test_plugin__example_runs_by_name_and_writes_its_tables(plugin_site, tmp_path):
    run_dir = tmp_path / "run"
    proc = _jaxal(plugin_site, ["domain=corridor", *SMALL], run_dir)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert set(os.listdir(run_dir)) == {"results.json", "corridor.csv", "corridor.md", ".hydra", "jaxal.log",
                                        "artifacts.npz", "per_repetition.csv"}
    res = json.loads((run_dir / "results.json").read_text())
    assert res["domain"] == "corridor" and res["conditions"] == ["y=2", "y=7"]  # the plug-in's YAML: goals [2, 7]
    assert res["methods"] == ["Proposed", "Random"] and res["batch_shape"] == [2, 2, 1, 2]
    for cond in res["conditions"]:
        for method in res["methods"]:
            per = res["per_repetition"][cond][method]
            assert len(per["goal_reached"]) == 2 and all(0.0 <= v <= 1.0 for v in per["goal_reached"])
            assert all(1.0 <= v <= 9.0 for v in per["terminal_position"])
    assert res["settings"]["domain"] == {"name": "corridor", "length": 9, "lanes": 2, "scale": 0.5, "goals": [2, 7],
                                         "n_paired": 30, "n_demos": 10, "horizon": 20}
    hydra_cfg = (run_dir / ".hydra" / "hydra.yaml").read_text()
    assert "path: jaxal_example_domain.configs\n      schema: pkg\n      provider: jaxal-domain" in hydra_cfg
    assert "Corridor: greedy rollouts reaching the true goal" in proc.stdout
    # the plug-in's own distribution and version, as its pyproject.toml gives them
    with open(os.path.join(EXAMPLE, "pyproject.toml"), "rb") as fh:
        project = tomllib.load(fh)["project"]
    assert res["environment"]["domain_package"] == {"name": project["name"], "version": project["version"]}


@pytest.mark.parametrize("args, line", [
    (["domain=corridor", "domain.length=1"], "jaxal: error: invalid config: domain.length=1: an integer >= 2"),
    (["domain=corridor", "domain.goals=[2,12]"],
     "jaxal: error: invalid config: domain.goals=12: positions in 1..9 (domain.length)"),
    (["domain=corridor", "domain.lenght=3"],
     "jaxal: error: invalid config: domain.lenght='3': not a key of domain; allowed: name, length, lanes, scale, "
     "goals, n_paired, n_demos, horizon"),
    (["domain=corridors"],
     "jaxal: error: domain='corridors': allowed: corridor, frozenlake, grid3d2d, linkarms, mc2pendulum"),
])
def test_plugin__bad_input_names_the_plugins_key(plugin_site, tmp_path, args, line):
    proc = _jaxal(plugin_site, args, tmp_path / "run")
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert [ln for ln in proc.stderr.splitlines() if ln.strip()] == [line]
