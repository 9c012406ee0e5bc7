"""jaxal.run: a domain by name from Python, composed, validated and run as the CLI does (tiny grid sizes)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml
from omegaconf import OmegaConf

import jaxal
from jaxal import config
from tests.conftest import REPO, TINY_GRID, run_cli
from tests.test_plugins import SMALL as PLUGIN_SMALL
from tests.test_plugins import plugin_site  # noqa: F401  (the example plug-in installed in a folder: a fixture)

TINY = TINY_GRID[1:]  # without "domain=grid3d2d": jaxal.run takes the domain as its first argument


def test_run__composes_the_yaml_defaults_runs_and_returns_load_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default folder is the CLI's, hydra.run.dir under the current directory
    run = jaxal.run("grid3d2d", [*TINY, "reirl.epsilon=0.1"])
    assert os.path.commonpath([run.path, str(tmp_path / "outputs")]) == str(tmp_path / "outputs")
    again = jaxal.load_run(run.path)
    assert run.results == again.results
    for name in run.artifacts:
        np.testing.assert_array_equal(run.artifacts[name], again.artifacts[name])
    s = run.settings
    # The override, and the YAML's own values where no override touched them (configs/config.yaml and
    # configs/domain/grid3d2d.yaml), not the dataclasses' defaults.
    assert s["reirl"]["epsilon"] == 0.1 and s["domain"]["agent_shape"] == [5, 5]
    composed = yaml.safe_load(open(os.path.join(REPO, "configs", "config.yaml")))
    assert s["reirl"]["n_iters"] == 60 and s["lscde"]["score"] == composed["lscde"]["score"]
    assert s["experiment"]["methods"] == composed["experiment"]["methods"]
    with open(os.path.join(run.path, "jaxal.log")) as fh:  # the progress lines, as the CLI's job logging writes
        assert "[jaxal.runner][INFO] - domain grid3d2d: building" in fh.read()
    with open(os.path.join(run.path, ".hydra", "overrides.yaml")) as fh:
        assert yaml.safe_load(fh) == ["domain=grid3d2d", *TINY, "reirl.epsilon=0.1"]


def test_run__same_settings_as_the_cli(tmp_path):
    # The CLI's --cfg job prints the composed config without running: jaxal.run must compose the same one.
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-m", "jaxal", *TINY_GRID, "--cfg", "job"], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    cli_cfg = yaml.safe_load(out.stdout)
    cli_settings = config.load(OmegaConf.create(cli_cfg))
    run = jaxal.run("grid3d2d", TINY, out_dir=tmp_path / "run")
    assert run.path == str(tmp_path / "run")
    ours = run.settings
    for section in ("domain", "lscde", "reirl", "irl", "vi", "features", "mapping"):
        want = dataclasses.asdict(getattr(cli_settings, section))
        got = {k: v for k, v in ours[section].items() if k in want}
        assert yaml.safe_load(yaml.safe_dump(got)) == yaml.safe_load(yaml.safe_dump(want)), section


@pytest.mark.parametrize("bad", [
    ["reirl.epsilonn=0.1"],  # an unknown key (checked before composing)
    ["experiment=nope"],  # an unknown option of a config group
    ["reirl.epsilon=-1"],  # a bad value (checked by config.load)
    ["lscde.n_kernels=many"],  # a value of the wrong type
])
def test_run__bad_override_is_the_clis_one_line_and_writes_nothing(tmp_path, bad):
    with pytest.raises(config.ConfigError) as err:
        jaxal.run("grid3d2d", [*TINY, *bad], out_dir=tmp_path / "api")
    assert not os.path.exists(tmp_path / "api")
    cli = run_cli([*TINY_GRID, *bad], tmp_path / "cli")
    assert cli.returncode == 2
    lines = [ln for ln in cli.stderr.splitlines() if ln.strip()]
    assert lines == [f"jaxal: error: {err.value}"]
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("domain, overrides, match", [
    ("nope", [], r"domain='nope': allowed: .*grid3d2d"),
    (3, [], r"domain: expected a domain name"),
    ("grid3d2d", "reirl.epsilon=0.1", r"overrides: expected a list of 'key=value' strings"),
    ("grid3d2d", ["domain=linkarms"], r"overrides: the domain is the first argument"),
    ("grid3d2d", ["experiment.seed=1,2"], r"'experiment.seed=1,2': a sweep; jaxal.run runs one job"),
])
def test_run__bad_arguments_one_line(tmp_path, domain, overrides, match):
    with pytest.raises(ValueError, match=match) as err:
        jaxal.run(domain, overrides, out_dir=tmp_path / "x")
    assert "\n" not in str(err.value) and not os.path.exists(tmp_path / "x")


def test_import_jaxal_run_needs_no_hydra():
    """The API needs neither Hydra nor OmegaConf (the config machinery); ``jaxal.run`` imports Hydra when called."""
    code = ("import sys, jaxal, jaxal.api; print('omegaconf' in sys.modules, 'hydra' in sys.modules); jaxal.run; "
            "print('hydra' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, JAX_PLATFORMS="cpu"))
    assert out.stdout.split() == ["False", "False", "False"], out.stdout + out.stderr


def test_run__a_plugin_domain_with_its_own_yaml(plugin_site, tmp_path):  # noqa: F811
    # The example plug-in's YAML (its config_dir) sets goals [2, 7]: composed as the CLI composes it.
    code = ("import json, sys, jaxal\n"
            f"run = jaxal.run('corridor', {PLUGIN_SMALL!r}, out_dir={str(tmp_path / 'run')!r})\n"
            "print(json.dumps([run.settings['domain'], list(run.coords['condition'])]))\n")
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=os.pathsep.join([plugin_site, REPO]))
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    domain, conditions = json.loads(proc.stdout.strip().splitlines()[-1])
    assert domain["goals"] == [2, 7] and domain["length"] == 9 and conditions == ["y=2", "y=7"]
