"""``jaxal.run(domain, overrides=[...])``: one run of a domain from Python, composed and validated as the CLI does.

For scripts and notebooks: ``jaxal.run("grid3d2d", ["experiment.n_reps=5"])`` is ``jaxal domain=grid3d2d
experiment.n_reps=5``: the same YAML defaults (Hydra's compose API on jaxal's configs/ and a plug-in's
``config_dir``), the same checks of option and key names before composing (``jaxal.cli``'s prechecks, with their
lines), the same validation and run (``jaxal.cli.run_checked``), and the same files in the run folder. It returns
``jaxal.load_run(folder)``. Hydra is imported here, inside the function, so ``import jaxal`` and ``jaxal.api`` stay
free of it.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
from collections.abc import Sequence

from jaxal import config


class OverrideError(config.ConfigError):
    """An override the CLI refuses before composing, with the CLI's own line (without its ``jaxal: error:``)."""

    def __init__(self, line: str):
        self.key = self.value = None
        self.allowed = line
        ValueError.__init__(self, line)


def _as_cli(check, *args):
    """Run one of ``jaxal.cli``'s prechecks; the line it would print and exit with becomes an ``OverrideError``."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            return check(*args)
    except SystemExit:
        lines = err.getvalue().strip().splitlines()
        line = lines[-1] if lines else "a bad override"
        raise OverrideError(line.removeprefix("jaxal: error: ")) from None


@contextlib.contextmanager
def _run_log(run_dir: str):
    """jaxal's progress lines into ``<run_dir>/jaxal.log`` while the run lasts, as the CLI's job logging writes them
    (configs/hydra/job_logging/jaxal.yaml). The file opens with the first line, which the runner logs once it has
    made the folder: a config that fails validation leaves nothing behind. The console is left to the caller's
    logging setup."""
    logger = logging.getLogger("jaxal")
    handler = logging.FileHandler(os.path.join(run_dir, "jaxal.log"), delay=True)
    handler.setFormatter(logging.Formatter("[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"))
    handler.setLevel(logging.INFO)
    level = logger.level
    logger.addHandler(handler)
    if logger.getEffectiveLevel() > logging.INFO:
        logger.setLevel(logging.INFO)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
        handler.close()


def _check_arguments(domain, overrides) -> list[str]:
    if not isinstance(domain, str) or not domain:
        raise ValueError(f"domain: expected a domain name (a str, e.g. 'grid3d2d'), got {domain!r}")
    if isinstance(overrides, str) or not isinstance(overrides, Sequence) or not all(
            isinstance(o, str) for o in overrides):
        raise ValueError(f"overrides: expected a list of 'key=value' strings, got {overrides!r}")
    if any(o.split("=", 1)[0].lstrip("+~") == "domain" for o in overrides):
        raise ValueError("overrides: the domain is the first argument, not a 'domain=' override")
    return [f"domain={domain}", *overrides]


def run(domain: str, overrides: Sequence[str] = (), *, out_dir: str | os.PathLike | None = None):
    """Compose a domain's config as ``jaxal domain=<domain> <overrides...>`` does, run it, and load its outputs.

    Args:
      domain: a registered domain's name (``jaxal --help`` lists them; plug-ins included).
      overrides: Hydra overrides as on the command line, e.g. ``["experiment.n_reps=5", "reirl.epsilon=0.1"]``
        (one job: a sweep such as ``experiment.seed=1,2`` is the CLI's ``-m``).
      out_dir: the run folder; default the CLI's, ``hydra.run.dir`` (``outputs/<date>/<time>`` under the current
        directory unless an override sets it).
    Returns:
      ``jaxal.artifacts.Run`` of the folder, as ``jaxal.load_run(out_dir)`` returns it (``.path`` is the folder).
    A run with ``experiment.x64=true`` switches JAX to float64 for the rest of the process (``jax_enable_x64``), as
    it does for the CLI's one process; the console gets the run's tables, and its progress lines go to the folder's
    ``jaxal.log`` (and to the console where the caller's logging shows INFO).

    Raises:
      ``jaxal.config.ConfigError`` (one line, the CLI's: an unknown domain, option or key, a bad value) before
      anything is written; ``ValueError`` for a ``domain`` or ``overrides`` of the wrong type.
    """
    args = _check_arguments(domain, overrides)
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf import OmegaConf, open_dict
    from omegaconf.errors import OmegaConfBaseException

    from jaxal import artifacts, cli
    from jaxal.io import atomic_write

    domains = _as_cli(cli.precheck_groups, args)
    _as_cli(cli.precheck_overrides, args, domains)
    sweeps = [o.input_line for o in cli.parse_overrides(args) if o.is_sweep_override()]
    if sweeps:
        raise OverrideError(f"{sweeps[0]!r}: a sweep; jaxal.run runs one job (sweep with the CLI: jaxal -m ...)")
    _as_cli(cli.add_domain_configs, domains)
    try:
        with initialize_config_dir(config_dir=cli.CONFIG_DIR, job_name="jaxal", version_base="1.3"):
            cfg = compose(config_name="config", overrides=args, return_hydra_config=True)
        run_dir = str(out_dir) if out_dir is not None else str(cfg.hydra.run.dir)
    except (HydraException, OmegaConfBaseException) as err:
        raise OverrideError(f"overrides: {str(err).strip().splitlines()[0]}") from None
    with open_dict(cfg):
        del cfg["hydra"]  # the CLI drops it too (run_checked); its ${hydra:} values exist only inside a Hydra app
    run_dir = os.path.abspath(run_dir)
    with _run_log(run_dir):
        cli.run_checked(cfg, run_dir)
    # Hydra's record of the job, as the CLI leaves it: collect reads a run's overrides from it.
    os.makedirs(os.path.join(run_dir, ".hydra"), exist_ok=True)
    atomic_write(os.path.join(run_dir, ".hydra", "config.yaml"), OmegaConf.to_yaml(cfg))
    atomic_write(os.path.join(run_dir, ".hydra", "overrides.yaml"), OmegaConf.to_yaml(OmegaConf.create(args)))
    return artifacts.load_run(run_dir)
