"""``python -m jaxal``: Hydra config -> validated settings -> one batched run -> files under Hydra's run dir.

Bad input stops before any work with ONE line naming the key, the value and what is allowed (exit code 2).
"""

from __future__ import annotations

import os
import sys
import time

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from jaxal import config

REPO_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG_DIR = os.path.join(REPO_DIR, "configs")
SWEEPS_DIR = os.path.join(REPO_DIR, "sweeps")
EXIT_BAD_CONFIG = 2


def register_sweeps(folder: str = SWEEPS_DIR) -> list[str]:
    """Make every ``sweeps/<name>.yaml`` the Hydra config ``sweep/<name>`` (package ``_global_``).

    sweeps/ is a top-level folder, not a group under configs/; storing its files in Hydra's ConfigStore makes
    ``python -m jaxal -m +sweep=seeds`` (and ``+sweep=[seeds,horizon]``) work from any working directory.
    """
    names = sorted(f[:-5] for f in os.listdir(folder) if f.endswith(".yaml")) if os.path.isdir(folder) else []
    store = ConfigStore.instance()
    for name in names:
        store.store(group="sweep", name=name, node=OmegaConf.load(os.path.join(folder, f"{name}.yaml")),
                    package="_global_", provider="jaxal")
    return names


register_sweeps()


def _fail(message: str) -> None:
    print(f"jaxal: error: {message}", file=sys.stderr)
    sys.exit(EXIT_BAD_CONFIG)


def _group_options(group: str) -> list[str]:
    folder = SWEEPS_DIR if group == "sweep" else os.path.join(CONFIG_DIR, group)
    return sorted(f[:-5] for f in os.listdir(folder) if f.endswith(".yaml"))


def precheck_groups(argv: list[str]) -> None:
    """Reject an unknown ``domain=``, ``experiment=`` or ``+sweep=`` before Hydra turns it into a long error."""
    for arg in argv:
        for group in ("domain", "experiment", "+sweep"):
            if arg.startswith(f"{group}="):
                values = arg.split("=", 1)[1].strip("[]").split(",")  # multirun: domain=a,b; +sweep=[a,b]
                allowed = _group_options(group.lstrip("+"))
                for value in values:
                    if value not in allowed:
                        _fail(f"{group}={value!r}: allowed: {', '.join(allowed)}")


def enable_compilation_cache() -> None:
    """JAX's persistent compilation cache, so repeated runs and multirun jobs do not each pay the compile.

    ``JAXAL_CACHE_DIR`` overrides the location; ``JAXAL_CACHE_DIR=off`` disables it. An optimisation only: on
    some CPUs the cache never hits, and results never depend on it.
    """
    import jax

    where = os.environ.get("JAXAL_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "jaxal", "jax"))
    if where.lower() in ("off", "0", "none", ""):
        return
    jax.config.update("jax_compilation_cache_dir", where)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def run(cfg: DictConfig, out_dir: str) -> dict:
    """Validate ``cfg``, run its experiment and write every output into ``out_dir``; returns results."""
    t_start = time.perf_counter()
    try:
        settings = config.load(cfg)
    except config.ConfigError as err:
        _fail(str(err))
    import jax

    if settings.experiment.x64:
        jax.config.update("jax_enable_x64", True)
    enable_compilation_cache()
    from jaxal import runner  # imports jax; after the config is known to be valid

    resolved = OmegaConf.to_container(cfg, resolve=True)
    resolved.pop("hydra", None)
    try:
        return runner.run(settings, resolved, out_dir, t_start)
    except config.ConfigError as err:  # found once JAX knows its devices (experiment.devices)
        _fail(str(err))


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def _hydra_main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    out_dir = HydraConfig.get().runtime.output_dir
    try:
        run(cfg, out_dir)
    except KeyboardInterrupt:
        print("jaxal: interrupted", file=sys.stderr)
        sys.exit(130)


def main() -> None:
    precheck_groups(sys.argv[1:])
    try:
        _hydra_main()
    except KeyboardInterrupt:
        print("jaxal: interrupted", file=sys.stderr)
        sys.exit(130)
