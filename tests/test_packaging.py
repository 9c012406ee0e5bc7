"""The installed package runs without the repository: a wheel ships configs/ and sweeps/, the console script, the
license and py.typed, and the config loader finds the shipped configs from a directory outside any checkout.

The wheel is built offline (``pip wheel --no-build-isolation``) with the environment's setuptools, so the test
skips when that is older than pyproject's build requirement (77) or pip is missing; nothing here needs the network.
"""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
import zipfile

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# What a source distribution holds (setup.py maps configs/ and sweeps/ into the package).
# The checkout's folders beside the package (the benchmarks, the float64 references, tests, examples, scripts) are
# copied too: the wheel must leave them out.
BESIDE = ("benchmarks", "reference", "tests", "examples", "scripts")
SOURCES = ("pyproject.toml", "setup.py", "README.md", "LICENSE", "jaxal", "hydra_plugins", "configs", "sweeps", *BESIDE)


def _setuptools_version() -> tuple[int, ...] | None:
    try:
        from importlib.metadata import version

        return tuple(int(p) for p in version("setuptools").split(".")[:2])
    except Exception:  # not installed, or an unparsable version
        return None


def _tree(folder: str) -> set[str]:
    return {os.path.relpath(os.path.join(d, f), folder).replace(os.sep, "/")
            for d, _, files in os.walk(folder) for f in files if f.endswith(".yaml")}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> str:
    have = _setuptools_version()
    if have is None or have < (77,):
        pytest.skip(f"setuptools {have} cannot build this project (needs >= 77, pyproject's build requirement)")
    src = tmp_path_factory.mktemp("src")
    for name in SOURCES:  # a copy, so the build leaves nothing (build/, *.egg-info) in the checkout
        path = os.path.join(REPO, name)
        if os.path.isdir(path):
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(path, src / name)
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation",
                           "--no-index", "-q", "-w", str(out)], capture_output=True, text=True, timeout=300)
    if proc.returncode != 0 and "No module named pip" in proc.stderr:
        pytest.skip("pip is not available")
    assert proc.returncode == 0, proc.stderr[-3000:]
    (path,) = [os.path.join(out, f) for f in os.listdir(out) if f.endswith(".whl")]
    return path


def test_wheel_ships_configs_sweeps_script_and_license(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder in ("configs", "sweeps"):
        want = {f"jaxal/{folder}/{rel}" for rel in _tree(os.path.join(REPO, folder))}
        assert want and want <= names, sorted(want - names)
    py = {os.path.relpath(os.path.join(d, f), REPO).replace(os.sep, "/")
          for d, _, files in os.walk(os.path.join(REPO, "jaxal")) for f in files if f.endswith(".py")}
    assert py <= names, sorted(py - names)  # every module, the namespace packages (core/, domains/) included
    assert "jaxal/py.typed" in names
    assert "jaxal/paper_values.csv" in names  # the paper's reported cells (jaxal.paper)
    # jaxal's multirun sweeper, in Hydra's plug-in namespace, which the wheel must not turn into a regular package
    # (an hydra_plugins/__init__.py would hide every other installed Hydra plug-in).
    assert "hydra_plugins/jaxal_sweeper/jaxal_sweeper.py" in names and "hydra_plugins/__init__.py" not in names
    outside = sorted(n for n in names if n.split("/", 1)[0] in BESIDE)
    assert not outside, outside  # the harness, the references, the tests and the example plug-in are not in it
    assert "jaxal/schemas/results.schema.json" in names  # results.json's JSON Schema (jaxal.artifacts)
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    info = os.path.dirname(meta)
    with zipfile.ZipFile(wheel) as z:
        metadata = z.read(meta).decode()
        entry_points = z.read(f"{info}/entry_points.txt").decode()
    assert "License-Expression: MIT" in metadata.splitlines()
    assert f"{info}/licenses/LICENSE" in names
    assert "jaxal = jaxal.cli:main" in entry_points
    domains = entry_points.split("[jaxal.domains]", 1)[1].split("\n[", 1)[0]  # the built-ins register as plug-ins
    assert {ln.strip() for ln in domains.splitlines() if ln.strip()} == {
        f"{name} = jaxal.domains.{name}:SPEC" for name in ("grid3d2d", "linkarms", "mc2pendulum", "frozenlake")}


def test_installed_package_finds_its_configs_outside_the_checkout(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}  # the extracted wheel, not the checkout, is on the path
    probe = ("import jaxal, jaxal.paths as p; print(jaxal.__file__); print(p.CONFIG_DIR); print(p.SWEEPS_DIR); "
             "print(p.CHECKOUT_DIR)")
    out = subprocess.run([sys.executable, "-c", probe], cwd=cwd, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    package, configs, sweeps, checkout = out.stdout.split()
    assert package == str(site / "jaxal" / "__init__.py")
    assert (configs, sweeps, checkout) == (str(site / "jaxal" / "configs"), str(site / "jaxal" / "sweeps"), "None")
    # Hydra composes from the shipped configs, a sweep config included, without running anything (--cfg job).
    composed = subprocess.run([sys.executable, "-m", "jaxal", "domain=linkarms", "+sweep=seeds", "--cfg", "job"],
                              cwd=cwd, env=env, capture_output=True, text=True, timeout=120)
    assert composed.returncode == 0, composed.stderr[-2000:]
    assert "name: linkarms" in composed.stdout and "horizon: 50" in composed.stdout
    bad = subprocess.run([sys.executable, "-m", "jaxal", "+sweep=nope"], cwd=cwd, env=env, capture_output=True,
                         text=True, timeout=120)
    assert bad.returncode == 2 and "allowed: horizon, seeds" in bad.stderr
    # A multirun instantiates the shipped sweeper (two jobs that fail validation: no JAX work).
    multi = subprocess.run([sys.executable, "-m", "jaxal", "-m", "experiment.seed=0,1", "experiment.n_reps=0",
                            f"hydra.sweep.dir={tmp_path / 'multi'}"], cwd=cwd, env=env, capture_output=True, text=True,
                           timeout=120)
    lines = [ln for ln in multi.stderr.splitlines() if ln.strip()]
    assert multi.returncode == 1 and len(lines) == 1 and "2 job(s) of the multirun failed" in lines[0], multi.stderr


def test_lazy_api_is_visible_to_type_checkers():
    """The ``if TYPE_CHECKING:`` re-exports in jaxal/__init__.py name exactly the lazily loaded API."""
    import jaxal

    tree = ast.parse(open(os.path.join(REPO, "jaxal", "__init__.py")).read())
    block = next(n for n in tree.body if isinstance(n, ast.If) and getattr(n.test, "id", None) == "TYPE_CHECKING")
    exported = [a.asname for n in block.body if isinstance(n, ast.ImportFrom) and n.module == "jaxal.api"
                for a in n.names if a.asname == a.name]
    assert sorted(exported) == sorted(jaxal._API)
