"""``python -m jaxal``: Hydra config -> validated settings -> one batched run -> files under Hydra's run dir.

Bad input stops before any work with ONE line naming the key, the value and what is allowed (exit code 2).
"""

from __future__ import annotations

import os
import sys
import time

import hydra
from omegaconf import DictConfig, OmegaConf

from jaxal import config

CONFIG_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs")
EXIT_BAD_CONFIG = 2


def _fail(message: str) -> None:
    print(f"jaxal: error: {message}", file=sys.stderr)
    sys.exit(EXIT_BAD_CONFIG)


def _group_options(group: str) -> list[str]:
    folder = os.path.join(CONFIG_DIR, group)
    return sorted(f[:-5] for f in os.listdir(folder) if f.endswith(".yaml"))


def precheck_groups(argv: list[str]) -> None:
    """Reject an unknown ``domain=`` or ``experiment=`` before Hydra turns it into a long error."""
    for arg in argv:
        for group in ("domain", "experiment"):
            if arg.startswith(f"{group}="):
                values = arg.split("=", 1)[1].split(",")  # multirun: domain=a,b
                allowed = _group_options(group)
                for value in values:
                    if value not in allowed:
                        _fail(f"{group}={value!r}: allowed: {', '.join(allowed)}")


def run(cfg: DictConfig, out_dir: str) -> dict:
    """Validate ``cfg``, run its experiment and write every output into ``out_dir``; returns results."""
    t_start = time.perf_counter()
    try:
        settings = config.load(cfg)
    except config.ConfigError as err:
        _fail(str(err))
    if settings.experiment.x64:
        import jax

        jax.config.update("jax_enable_x64", True)
    from jaxal import runner  # imports jax; after the config is known to be valid

    resolved = OmegaConf.to_container(cfg, resolve=True)
    resolved.pop("hydra", None)
    return runner.run(settings, resolved, out_dir, t_start)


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
