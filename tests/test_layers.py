"""No import runs upward: every jaxal module imports only modules of its own layer or below (docs/design.md 2).

The layers, from the bottom: the kernels (``jaxal.core``); the file writers and paths, which import nothing of
jaxal, and the engine's chunk runner, which imports only the progress log (forward RL in a domain runs on it too);
the config and the Domain interface; the domains; the engine (``jaxal.engine``: plan, repetition, devices, batch,
compile-ahead) and the report (outputs); the runner; and the entry points (CLI, reproduce, collect, the public
API, the package itself). The source files are parsed (ast), so imports inside functions count as much as those at
the top of a module.
"""

from __future__ import annotations

import ast
import os

import pytest

from tests.conftest import REPO

# Module name prefix -> layer (the longest matching prefix wins); a module may import its own layer or below.
LAYERS = {
    "jaxal.core": 0,
    # The field rules and ConfigError import nothing heavy: the stages' configs in jaxal.core declare their
    # fields with them.
    "jaxal.rules": 0,
    "jaxal.errors": 0,
    "jaxal.io": 1,
    "jaxal.paths": 1,
    "jaxal.version": 1,
    "jaxal.paper": 1,  # the paper's values and the verdict rule (imports nothing of jaxal): the domains' tables
    "jaxal.figures": 1,  # saving a figure and checking its text does not overlap (imports nothing of jaxal)
    "jaxal.progress": 1,  # the batch's progress log (imports nothing of jaxal)
    "jaxal.engine.chunks": 1,  # chunked compile-and-run (imports only jaxal.progress): the batch's and forward RL's
    "jaxal.machine": 1,  # the machine, versions and git revision a run records (imports paths alone)
    "jaxal.config": 2,
    "jaxal.registry": 2,
    "jaxal.domains.base": 2,
    "jaxal.gym": 2,  # gymnasium models as tabular MDPs: below the domains, which read them
    "jaxal.domains": 3,
    "jaxal.engine": 4,
    "jaxal.report": 4,
    "jaxal.artifacts": 4,
    "jaxal.runner": 5,
    "jaxal.cli": 6,
    "jaxal.reproduce": 6,
    "jaxal.collect": 6,
    "jaxal.api": 6,
    "jaxal.bench": 6,
    "jaxal.__main__": 6,
    "jaxal": 6,
}


def layer(module: str) -> int:
    matches = [p for p in LAYERS if module == p or module.startswith(p + ".")]
    if not matches:
        raise KeyError(f"{module} has no layer in tests/test_layers.py's LAYERS: give it one")
    return LAYERS[max(matches, key=len)]


def modules(root: str) -> dict[str, str]:
    """Module name -> source path of every .py file of the package under ``root``."""
    out = {}
    for folder, subdirs, files in os.walk(os.path.join(root, "jaxal")):
        subdirs[:] = [d for d in subdirs if not d.startswith((".", "__"))]
        for name in files:
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                mod = os.path.relpath(path, root)[:-3].replace(os.sep, ".")
                out[mod.removesuffix(".__init__")] = path
    return out


def imported(module: str, source: str, known: set[str], is_package: bool = False) -> set[str]:
    """The jaxal modules ``source`` imports anywhere (top level, functions, TYPE_CHECKING blocks).

    ``from pkg import name`` counts as an import of ``pkg.name`` where that is a module, else of ``pkg``.
    """
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "jaxal"}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolved against the importing module's package
                package = module.split(".") if is_package else module.split(".")[:-1]
                package = package[: len(package) - (node.level - 1)]
                base = ".".join(package + ([node.module] if node.module else []))
            if base.split(".")[0] == "jaxal":
                out |= {f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names}
    return out


def upward_imports(root: str) -> list[str]:
    mods = modules(root)
    bad = []
    for mod, path in sorted(mods.items()):
        with open(path) as fh:
            targets = imported(mod, fh.read(), set(mods), path.endswith("__init__.py"))
        for target in sorted(targets):
            if layer(target) > layer(mod):
                bad.append(f"{mod} (layer {layer(mod)}) imports {target} (layer {layer(target)})")
    return bad


def test_layers__no_module_imports_a_higher_layer():
    assert upward_imports(REPO) == []


def test_layers__every_module_has_a_layer_and_the_domains_sit_below_the_engine():
    for mod in modules(REPO):
        layer(mod)  # raises for a module without one
    assert layer("jaxal.domains.mc2pendulum.copdac") < layer("jaxal.engine.batch") < layer("jaxal.runner")
    assert layer("jaxal.engine.chunks") < layer("jaxal.domains.mc2pendulum.copdac")  # forward RL runs on it
    assert layer("jaxal.io") < layer("jaxal.domains.grid3d2d") and layer("jaxal.core.keys") == 0


@pytest.mark.parametrize("source, target", [
    ("def tables():\n    from jaxal.runner import TableSpec\n", "jaxal.runner"),  # inside a function
    ("import jaxal.report\n", "jaxal.report"),
    ("from jaxal.engine import batch\n", "jaxal.engine.batch"),
    ("from jaxal.engine.plan import row_labels\n", "jaxal.engine.plan"),
    ("from jaxal import __version__\n", "jaxal"),
    ("from ...runner import TableSpec\n", "jaxal.runner"),  # relative, from jaxal/domains/mc2pendulum/domain.py
])
def test_layers__finds_an_upward_import_wherever_it_is_written(tmp_path, source, target):
    pkg = tmp_path / "jaxal"
    for sub in ("core", "engine", "domains/mc2pendulum"):
        (pkg / sub).mkdir(parents=True)
    for name in ("__init__.py", "runner.py", "report.py", "engine/__init__.py", "engine/batch.py", "engine/plan.py",
                 "core/__init__.py", "domains/__init__.py", "domains/mc2pendulum/__init__.py"):
        (pkg / name).write_text("")
    (pkg / "domains" / "mc2pendulum" / "domain.py").write_text(source)
    bad = upward_imports(str(tmp_path))
    assert bad == [f"jaxal.domains.mc2pendulum.domain (layer 3) imports {target} (layer {layer(target)})"]


def _mutable_globals(source: str) -> list[str]:
    """Top-level names bound to a mutable value: a dict, list or set display or comprehension, or a call (an
    object whose state could change: a lock, an event, a cache). Upper-case constants of immutable values pass."""
    bad = []
    for node in ast.parse(source).body:
        targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) \
            else []
        value = getattr(node, "value", None)
        mutable = (ast.Dict, ast.List, ast.Set, ast.DictComp, ast.ListComp, ast.SetComp, ast.Call)
        if value is not None and isinstance(value, mutable):
            bad += [t.id for t in targets if isinstance(t, ast.Name)]
    return bad


def test_layers__the_engine_keeps_no_mutable_module_state():
    """No module global steers a run: the progress log, the compile-ahead and the plan belong to their caller."""
    engine = os.path.join(REPO, "jaxal", "engine")
    paths = [os.path.join(engine, f) for f in sorted(os.listdir(engine)) if f.endswith(".py")]
    found = {}
    for path in [*paths, os.path.join(REPO, "jaxal", "progress.py")]:
        with open(path) as fh:
            names = [n for n in _mutable_globals(fh.read()) if n != "log"]  # logging.getLogger: the logger itself
        if names:
            found[os.path.relpath(path, REPO)] = names
    assert found == {}
    assert _mutable_globals("_AHEAD: dict = {}\nLOCK = threading.Lock()\nSTEPS = 10\n") == ["_AHEAD", "LOCK"]
