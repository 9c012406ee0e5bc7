"""Packaging beyond pyproject.toml: ship the repository's top-level ``configs/`` and ``sweeps/`` inside the package.

The repository keeps both folders at its top level (Hydra's config tree and the multirun sweeps); a wheel installs
them as ``jaxal/configs`` and ``jaxal/sweeps``, where ``jaxal.paths`` finds them, so an installed jaxal runs from
any directory. An editable install keeps reading the repository's folders.
"""

from setuptools import find_namespace_packages, setup

DATA = {"jaxal.configs": "configs", "jaxal.sweeps": "sweeps"}
# Every folder of the data trees is a (data-only) package, so setuptools installs its YAML files as declared data.
DATA_PACKAGES = [f"{name}.{sub}" for name, folder in DATA.items() for sub in find_namespace_packages(where=folder)]

setup(
    # jaxal.core and jaxal.domains have no __init__.py (namespace packages), hence the namespace search.
    # hydra_plugins/jaxal_sweeper: jaxal's multirun sweeper, where Hydra looks for plug-ins (hydra_plugins stays a
    # namespace package, shared with the other installed Hydra plug-ins).
    packages=[*find_namespace_packages(include=["jaxal", "jaxal.*"], exclude=["*.__pycache__"]),
              *find_namespace_packages(include=["hydra_plugins.*"], exclude=["*.__pycache__"]), *DATA,
              *DATA_PACKAGES],
    package_dir=DATA,
    # jaxal/schemas/ (a data-only namespace package): the JSON Schema of results.json; paper_values.csv: the
    # paper's reported cells (jaxal.paper).
    package_data={"jaxal": ["py.typed", "paper_values.csv"], "jaxal.schemas": ["*.json"],
                  **{name: ["*.yaml"] for name in [*DATA, *DATA_PACKAGES]}},
)
