"""``jaxal --version`` (jaxal's version and JAX's, not only Hydra's) and the head of ``jaxal --help``: a
description, every registered domain (plug-ins included), examples, then Hydra's own help."""

from __future__ import annotations

import importlib.metadata as md
import os
import subprocess
import sys

from jaxal import cli, registry
from jaxal.version import __version__
from tests.conftest import REPO
from tests.test_plugins import fake_entry_points, plugin_site  # noqa: F401  (fixtures)


def _jaxal(args: list[str], env: dict | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, JAX_PLATFORMS="cpu", HYDRA_FULL_ERROR="0", **(env or {}))
    return subprocess.run([sys.executable, "-m", "jaxal", *args], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=120)


def test_version__names_jaxal_then_jax():
    proc = _jaxal(["--version"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    first, second = proc.stdout.splitlines()
    assert first == f"jaxal {__version__}"
    assert second.startswith(f"jax {md.version('jax')}, jaxlib {md.version('jaxlib')}, hydra-core "
                             f"{md.version('hydra-core')}, Python ")
    assert "Hydra 1.3" not in proc.stdout  # Hydra's own --version names only itself


def test_help__description_domains_and_examples_come_before_hydras_help():
    proc = _jaxal(["--help"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = proc.stdout
    assert out.startswith("jaxal: apprenticeship learning in an incompatible feature space.")
    head, hydra = out.split("-" * 100, 1)
    for name in registry.names():
        assert f"\n  {name} " in head, name
    assert "grid3d2d       (jaxal): 3D -> 2D grid world (paper sec. IV-A" in head
    assert "Examples:\n  jaxal domain=grid3d2d\n" in head and "python -m jaxal.reproduce --quick" in head
    assert "jaxal --version" in head and "-sc install=bash" in head
    assert "== Configuration groups ==" in hydra and "== Config ==" in hydra  # Hydra's help follows, whole


def test_help__lists_an_installed_plugin_with_its_package(plugin_site):  # noqa: F811
    proc = _jaxal(["--help"], env={"PYTHONPATH": plugin_site})
    assert proc.returncode == 0, proc.stderr[-3000:]
    (line,) = [ln for ln in proc.stdout.splitlines() if ln.startswith("  corridor ")]
    assert "(jaxal-example-domain)" in line


def test_domain_lines__one_per_registered_name_without_importing_it(fake_entry_points):  # noqa: F811
    ep = md.EntryPoint
    fake_entry_points(ep("grid3d2d", "jaxal.domains.grid3d2d:SPEC", registry.GROUP),
                      ep("nowhere", "no_such_package.domain:SPEC", registry.GROUP))
    lines = cli.domain_lines()
    assert [ln.split()[0] for ln in lines] == registry.names() and "nowhere" in registry.names()
    # no module to read (and none imported): the name and the provider alone
    assert lines[registry.names().index("nowhere")] == "  nowhere        (jaxal)"


def test_print_version_or_help__only_version_stops(capsys):
    assert cli.print_version_or_help(["domain=linkarms", "--version"]) is True
    assert capsys.readouterr().out.startswith(f"jaxal {__version__}\n")
    assert cli.print_version_or_help(["--help"]) is False
    assert capsys.readouterr().out.startswith("jaxal: apprenticeship learning")
    assert cli.print_version_or_help(["domain=linkarms"]) is False and capsys.readouterr().out == ""
