"""The documentation's Python examples run as written, so they cannot rot.

Each page's ```python blocks are joined in order into one script (a later block may use what an earlier one
defined, as a reader running them one after another would) and run in a fresh interpreter in an empty folder, with
``JAXAL_DOCS_SMALL=1`` set: a block that would take long at a reader's sizes reads it to run small
(``n_seeds = 2 if os.environ.get("JAXAL_DOCS_SMALL") else 20``). Shell blocks (``make run``, ``python -m jaxal
...``) run the paper's experiments for minutes; they are not run here.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# docs/gymnasium.md's blocks run in tests/test_docs_gymnasium.py, which also checks what its example prints.
PAGES = ("README.md", "docs/api.md")
BLOCK = re.compile(r"^```python\n(.*?)^```$", re.MULTILINE | re.DOTALL)


def python_blocks(text: str) -> list[str]:
    """The bodies of a Markdown page's ```python blocks, in page order."""
    return BLOCK.findall(text)


def page_script(page: str) -> str:
    blocks = python_blocks(open(os.path.join(REPO, page)).read())
    return "\n".join(f"# --- {page}, python block {i + 1}\n{body}" for i, body in enumerate(blocks))


def test_docs__blocks_are_found_in_order():
    text = "x\n```python\na = 1\n```\n```\nmake run\n```\n```python\nb = a + 1\n```\n"
    assert python_blocks(text) == ["a = 1\n", "b = a + 1\n"]
    for page in PAGES:
        assert python_blocks(open(os.path.join(REPO, page)).read()), f"{page} has no python block"


def _env() -> dict:
    env = dict(os.environ, JAXAL_DOCS_SMALL="1", JAX_PLATFORMS="cpu", HYDRA_FULL_ERROR="0",
               PYTHONPATH=os.pathsep.join([REPO, os.environ.get("PYTHONPATH", "")]))
    # The pages' own jax calls share the compilation cache the CLI uses (jaxal.cli.enable_compilation_cache): an
    # optimisation only, so that a second run of this test does not compile everything again.
    cache = os.environ.get("JAXAL_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "jaxal", "jax"))
    if cache.lower() not in ("off", "0", "none", ""):
        env.setdefault("JAX_COMPILATION_CACHE_DIR", cache)
        env.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
    return env


@pytest.fixture(scope="module")
def page_runs(tmp_path_factory):
    """Every page's script started at once (each compiles mostly on one core), then waited for by its test."""
    procs = {}
    for page in PAGES:
        folder = tmp_path_factory.mktemp(page.replace("/", "_").replace(".", "_"))
        (folder / "page.py").write_text(page_script(page))
        procs[page] = subprocess.Popen([sys.executable, "page.py"], cwd=folder, env=_env(), text=True,
                                       stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    yield procs
    for proc in procs.values():
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("page", PAGES)
def test_docs__python_blocks_run_as_one_script(page, page_runs):
    try:
        _, err = page_runs[page].communicate(timeout=600)
    except subprocess.TimeoutExpired:
        page_runs[page].kill()
        pytest.fail(f"{page}'s python blocks did not finish in 600 s")
    assert page_runs[page].returncode == 0, f"{page}'s python blocks failed:\n{err[-3000:]}"


LINK = re.compile(r"\]\(([^)\s]+)\)")


def _anchors(text: str) -> set[str]:
    """GitHub's anchors of a page's headings: lower case, punctuation dropped, spaces to hyphens."""
    heads = re.findall(r"^#+ (.+)$", re.sub(r"^```.*?^```$", "", text, flags=re.M | re.S), flags=re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in heads}


def test_docs__relative_links_resolve():
    """Every relative link of README.md and docs/*.md names a file of the repository (and a heading of it where it
    names one), so moving a section cannot leave a link behind."""
    pages = ["README.md"] + [f"docs/{n}" for n in sorted(os.listdir(os.path.join(REPO, "docs"))) if n.endswith(".md")]
    broken = []
    for page in pages:
        for target in LINK.findall(open(os.path.join(REPO, page)).read()):
            if re.match(r"[a-z]+:", target):
                continue  # http(s), mailto: not checked here
            path, _, anchor = target.partition("#")
            full = os.path.normpath(os.path.join(REPO, os.path.dirname(page), path or os.path.basename(page)))
            if not os.path.exists(full):
                broken.append(f"{page}: {target} (no such file)")
            elif anchor and full.endswith(".md") and anchor not in _anchors(open(full).read()):
                broken.append(f"{page}: {target} (no such heading)")
    assert not broken, "\n".join(broken)
