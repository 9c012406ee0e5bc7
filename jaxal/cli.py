"""``jaxal`` / ``python -m jaxal``: Hydra config -> validated settings -> one batched run -> files in Hydra's run dir.

Bad input stops before any work with ONE line naming the key, the value and what is allowed (exit code 2). In a
multirun a job with a bad value (or any failure) is recorded in its folder's ``error.txt`` and reported to Hydra as
a failed job (``JobFailed``: its JobReturn's status is FAILED); jaxal's sweeper (configs/hydra/sweeper/jaxal.yaml)
runs the other jobs, and the multirun ends with one line naming the failed jobs (exit code 1). Option names and keys
are checked before Hydra composes, with Hydra's own override parser; values inside each job.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time
import traceback

import hydra
from hydra.core.config_search_path import ConfigSearchPath
from hydra.core.config_store import ConfigStore
from hydra.experimental.callback import Callback
from hydra.plugins.search_path_plugin import SearchPathPlugin
from omegaconf import DictConfig, OmegaConf

from jaxal import config
from jaxal.io import atomic_write
from jaxal.paths import CONFIG_DIR, SWEEPS_DIR  # the installed package's copies, or the checkout's folders

EXIT_BAD_CONFIG = 2
EXIT_JOBS_FAILED = 1  # a multirun whose every job ran, some of them failed
EXIT_INTERRUPTED = 130
ERROR_FILE = "error.txt"  # in a failed multirun job's folder: why it failed

log = logging.getLogger(__name__)


def register_sweeps(folder: str = SWEEPS_DIR) -> list[str]:
    """Make every ``sweeps/<name>.yaml`` the Hydra config ``sweep/<name>`` (package ``_global_``).

    sweeps/ is a folder beside configs/, not a group in it; storing its files in Hydra's ConfigStore makes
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
    """The names a config group accepts: its YAML files, and for ``domain`` every registered domain too (a plug-in
    brings its YAML on its own search path, see ``add_domain_configs``)."""
    folder = SWEEPS_DIR if group == "sweep" else os.path.join(CONFIG_DIR, group)
    found = {f[:-5] for f in os.listdir(folder) if f.endswith(".yaml")} if os.path.isdir(folder) else set()
    if group == "domain":
        from jaxal import registry  # names only: no domain is imported

        found |= set(registry.names())
    return sorted(found)


def parse_overrides(overrides: list[str]) -> list:
    """Hydra's own parse of the command line's overrides (sweeps included: ``a,b``, ``choice()``, ``range()``,
    ``glob()``, ``interval()``); a syntax error is one line and exit code 2 (Hydra's own takes several lines)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import OverrideParseException

    parser = OverridesParser.create()
    parsed = []
    for arg in overrides:
        try:
            parsed.extend(parser.parse_overrides([arg]))
        except OverrideParseException as err:
            _fail(f"invalid override {arg!r}: {str(err).splitlines()[0]}")
    return parsed


def group_values(override, options: list[str]) -> list[str]:
    """The options an override of a config group selects, as Hydra's sweeper enumerates them: each choice of a
    sweep (``a,b``, ``choice(a,b)``, ``range(...)``), the matches of a ``glob(...)`` among ``options``, each item of
    a list (``+sweep=[seeds,horizon]``), else the one value. An interval sweep selects nothing (Hydra rejects it
    for a group)."""
    from hydra.core.override_parser.types import Glob

    value = override.value()
    if isinstance(value, Glob):
        return value.filter(options)
    if override.is_discrete_sweep():
        return list(override.sweep_string_iterator())
    if override.is_sweep_override():
        return []
    if isinstance(value, list):
        return [str(v) for v in value]
    return [str(value)]


def precheck_groups(overrides: list[str]) -> list[str]:
    """Reject an unknown ``domain=``, ``experiment=`` or ``+sweep=`` option before Hydra composes (its own error
    takes several lines; in a multirun it would stop the sweep before any job). Returns the domains the command
    line runs: those of its last ``domain`` override (every option of a sweep or glob), else the default."""
    domains = [_default_domain()]
    for o in parse_overrides(overrides):
        group = o.key_or_group
        if group not in ("domain", "experiment", "sweep") or o.is_delete() or o.package is not None:
            continue
        allowed = _group_options(group)
        values = group_values(o, allowed)
        name = ("+" if o.is_add() else "") + group
        for value in values:
            if value not in allowed:
                _fail(f"{name}={value!r}: allowed: {', '.join(allowed)}")
        if group == "domain" and values:
            domains = values
    return domains


class DomainConfigs(SearchPathPlugin):
    """Appends the config folders of the chosen plug-in domains (``DomainSpec.config_dir``) to Hydra's search
    path, after jaxal's own configs (which therefore win on a clash). Registered by ``add_domain_configs``, so
    it changes jaxal's search path only, not that of every Hydra application in the environment."""

    paths: tuple[str, ...] = ()

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        for path in self.paths:
            search_path.append(provider="jaxal-domain", path=path)


def add_domain_configs(domains: list[str]) -> list[str]:
    """Put the YAML of each chosen domain that jaxal's configs/domain/ lacks (a plug-in) where Hydra finds it:
    its spec's ``config_dir`` on the search path, or, without one, a ``domain/<name>`` node of just its name (the
    Config's defaults). Imports those plug-ins; returns the folders added."""
    from hydra.core.plugins import Plugins

    from jaxal import registry

    folder = os.path.join(CONFIG_DIR, "domain")
    built_in = {f[:-5] for f in os.listdir(folder) if f.endswith(".yaml")}
    paths = []
    for name in dict.fromkeys(domains):
        if name in built_in:
            continue
        try:
            spec = registry.get(name)
        except config.ConfigError as err:
            _fail(str(err))
        if spec.config_dir is None:
            ConfigStore.instance().store(group="domain", name=name, node={"domain": {"name": name}},
                                         package="_global_", provider="jaxal")
        elif spec.config_dir not in paths:
            paths.append(spec.config_dir)
    DomainConfigs.paths = tuple(paths)
    Plugins.instance().register(DomainConfigs)
    return paths


def _default_domain() -> str:
    for item in OmegaConf.load(os.path.join(CONFIG_DIR, "config.yaml")).get("defaults", []):
        if isinstance(item, DictConfig) and "domain" in item:
            return str(item["domain"])
    return "grid3d2d"


def precheck_overrides(overrides: list[str], domains: list[str]) -> None:
    """Key names, before Hydra: ``reirl.epsilonn=0.1`` stops with one line and exit code 2 (Hydra's own error would
    take several lines and exit 1, and in a multirun would stop the sweep before any job). A ``domain.`` key must
    exist in every domain the command line runs. Keys added with ``+`` are left to ``config.load``, inside the
    job, which names them too; values are checked there as well (``run``)."""
    parsed = parse_overrides(overrides)
    interval = next((o for o in parsed if o.is_interval_sweep()), None)
    if interval is not None and not any(o.key_or_group == "hydra/sweeper" for o in parsed):
        _fail(f"{interval.input_line!r}: an interval is sampled, not enumerated: it needs a sweeper that samples, "
              "e.g. hydra/sweeper=optuna (Hydra's basic sweeper takes a,b, choice(), range() and glob())")
    for o in parsed:
        key = o.key_or_group
        if o.is_add() or o.is_force_add() or o.is_delete() or o.package is not None:
            continue
        if key in ("domain", "experiment", "sweep") or o.is_hydra_override() or "/" in key:
            continue  # config groups and Hydra's own keys
        for domain in dict.fromkeys(domains):
            problem = config.key_error(key, [domain])
            if problem is not None:
                where = f" (with domain={domain})" if len(set(domains)) > 1 else ""
                _fail(str(config.ConfigError(key, o.input_line.split("=", 1)[1], problem + where)))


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


def run(cfg: DictConfig, out_dir: str, ahead=None) -> dict:
    """Validate ``cfg``, run its experiment and write every output into ``out_dir``; returns results. A bad value
    is one line on stderr and exit code 2. ``ahead``: a ``jaxal.engine.ahead.CompileAhead`` whose batch the run
    takes where it holds one for these settings (``jaxal.reproduce``)."""
    try:
        return run_checked(cfg, out_dir, ahead=ahead)
    except config.ConfigError as err:
        _fail(str(err))


def run_checked(cfg: DictConfig, out_dir: str, job_line: str | None = None, ahead=None) -> dict:
    """``run``, raising ``ConfigError`` on a bad value (a multirun job records it and the sweep goes on). With a
    ``job_line`` (a multirun job's number and overrides) the run prints that one line with its headline, time and
    folder instead of its tables."""
    t_start = time.perf_counter()
    settings = config.load(cfg)
    import jax

    if settings.experiment.x64:
        jax.config.update("jax_enable_x64", True)
    enable_compilation_cache()
    from jaxal import runner  # imports jax; after the config is known to be valid
    from jaxal.engine import devices

    resolved = OmegaConf.to_container(cfg, resolve=True)
    resolved.pop("hydra", None)
    devices.cpu_opt_level()  # JAXAL_XLA_CPU_OPT_LEVEL, checked before the build
    # ConfigError once JAX knows its devices too
    return runner.run(settings, resolved, out_dir, t_start, tables_to_console=job_line is None, job_line=job_line,
                      ahead=ahead)


# ---------------------------------------------------------------------------------------------------------
# A multirun goes on past a bad job


class JobFailed(Exception):
    """A multirun job that failed, as its task function raises it for Hydra (which records the job as FAILED, with
    this as its return value); the message is the job's one line, also in its ``error.txt``. Only the line travels
    (it pickles from a launcher's worker process to the sweeper); the traceback, if any, is in ``error.txt``."""


def record_failure(out_dir: str, num: int, err: Exception) -> str:
    """Write why a multirun job failed into its folder (``error.txt``: the one line, then a traceback unless it is
    a ``ConfigError``) and log it; returns the line."""
    line = str(err) if isinstance(err, config.ConfigError) else f"{type(err).__name__}: {err}".splitlines()[0]
    text = line + "\n"
    if not isinstance(err, config.ConfigError):
        text += "".join(traceback.format_exception(err))
    os.makedirs(out_dir, exist_ok=True)
    atomic_write(os.path.join(out_dir, ERROR_FILE), text)  # like every output: complete or absent
    log.error("job #%s failed: %s", num, line, exc_info=None if isinstance(err, config.ConfigError) else err)
    return line


def _error_files(sweep_dir: str) -> dict[str, int]:
    """Every ``error.txt`` below ``sweep_dir`` (job folders may nest: ``hydra.sweep.subdir``) -> its mtime in ns."""
    found = {}
    for folder, _, files in os.walk(sweep_dir):
        if ERROR_FILE in files:
            path = os.path.join(folder, ERROR_FILE)
            found[path] = os.stat(path).st_mtime_ns
    return found


def _job_of(job_dir: str, sweep_dir: str) -> tuple[int | None, str]:
    """(job number, overrides) of a job folder, from Hydra's own record of the job (``.hydra/``)."""
    hydra_yaml = os.path.join(job_dir, ".hydra", "hydra.yaml")
    if not os.path.exists(hydra_yaml):  # hydra.output_subdir=null: the folder is all there is
        return None, os.path.relpath(job_dir, sweep_dir)
    job = OmegaConf.load(hydra_yaml).hydra
    return int(job.job.num), " ".join(job.overrides.task)


class FailedJobs(Callback):
    """Collects the jobs of a multirun that failed, from the ``error.txt`` their folders hold (written by
    ``record_failure`` wherever the launcher ran them: this process, joblib's workers, SLURM nodes); ``main`` ends
    the multirun with one line naming them. Only files written during this multirun count: those present before
    it keep their timestamps (a job removes its folder's old one first)."""

    before: dict[str, int] = {}
    failed: list[tuple[int | None, str, str]] = []  # (job number, overrides, error line)
    sweep_dir: str | None = None  # the multirun's folder, for its closing line

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        FailedJobs.before = _error_files(str(config.hydra.sweep.dir))
        FailedJobs.failed = []
        FailedJobs.sweep_dir = None

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        sweep_dir = str(config.hydra.sweep.dir)
        failed = []
        for path, mtime in _error_files(sweep_dir).items():
            if FailedJobs.before.get(path) == mtime:
                continue
            with open(path) as fh:
                line = fh.readline().strip()
            num, overrides = _job_of(os.path.dirname(path), sweep_dir)
            failed.append((num, overrides, line))
        FailedJobs.failed = sorted(failed, key=lambda f: (f[0] is None, f[0] or 0, f[1]))
        FailedJobs.sweep_dir = sweep_dir


def register_sweeper(multirun: bool, overrides: list[str]) -> None:
    """Register jaxal's sweeper (configs/hydra/sweeper/jaxal.yaml) with Hydra by name. Hydra finds plug-ins by
    listing the ``hydra_plugins`` folders on the path, which misses a package that an editable install maps (its
    import hook lists no modules); registering the imported class does not depend on that. A multirun that needs
    the sweeper and cannot import it (an editable install made before it existed) stops with one line."""
    from hydra.core.plugins import Plugins

    try:
        from hydra_plugins.jaxal_sweeper.jaxal_sweeper import JaxalSweeper
    except ImportError as err:
        if multirun and not any(o.lstrip("+~").startswith("hydra/sweeper=") for o in overrides):
            _fail(f"jaxal's multirun sweeper cannot be imported ({err}): reinstall jaxal (pip install -e .)")
        return
    Plugins.instance().register(JaxalSweeper)


def failed_jobs_line(failed: list[tuple[int | None, str, str]]) -> str:
    """The one line a multirun with failed jobs ends with: each job's number, overrides and error."""
    jobs = "; ".join(f"#{num} ({overrides}): {line}" if num is not None else f"{overrides}: {line}"
                     for num, overrides, line in failed)
    return f"{len(failed)} job(s) of the multirun failed (each one's {ERROR_FILE} says why): {jobs}"


def exit_interrupted() -> None:
    """Ctrl-C: one line and exit code 130, at once. ``os._exit`` skips the interpreter's shutdown, which can crash
    (SIGSEGV) while XLA still compiles on another thread; every output file is written atomically, so nothing
    half-written is left behind under its real name."""
    try:
        print("jaxal: interrupted", file=sys.stderr, flush=True)
        sys.stdout.flush()
    except Exception:  # a closed pipe must not keep the process alive
        pass
    os._exit(EXIT_INTERRUPTED)


def watch_interrupts(grace_s: float = 1.0) -> None:
    """End the run ``grace_s`` after a SIGINT even when the main thread is inside a long C++ call (an XLA compile),
    where Python would raise KeyboardInterrupt only once that call returns. The signal's wake-up byte reaches this
    thread at once (``signal.set_wakeup_fd``); the normal path (KeyboardInterrupt) usually gets there first."""
    if threading.current_thread() is not threading.main_thread():
        return
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    signal.set_wakeup_fd(write_fd)

    def watch() -> None:
        while True:
            data = os.read(read_fd, 64)
            if signal.SIGINT in data:
                time.sleep(grace_s)
                exit_interrupted()

    threading.Thread(target=watch, name="jaxal-interrupt", daemon=True).start()


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def _hydra_main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    hydra_cfg = HydraConfig.get()
    out_dir = hydra_cfg.runtime.output_dir
    try:
        if hydra_cfg.mode != RunMode.MULTIRUN:
            run(cfg, out_dir)
            return
        stale = os.path.join(out_dir, ERROR_FILE)  # a reused job folder: an earlier failure is not this job's
        if os.path.exists(stale):
            os.remove(stale)
        try:
            overrides = " ".join(hydra_cfg.overrides.task)
            run_checked(cfg, out_dir, job_line=f"job #{hydra_cfg.job.num} ({overrides or 'defaults'})")
        except Exception as err:  # noqa: BLE001  (recorded, then reported to Hydra as this job's failure)
            raise JobFailed(record_failure(out_dir, hydra_cfg.job.num, err)) from None
    except KeyboardInterrupt:
        exit_interrupted()


# ---------------------------------------------------------------------------------------------------------
# --version and the head of --help (Hydra's own help follows it)

DESCRIPTION = (
    "jaxal: apprenticeship learning in an incompatible feature space. An expert is observed in its own features, a "
    "learner acts in others; a conditional density (LSCDE) maps the expert's demonstrations into the learner's "
    "feature space, REIRL estimates a reward there, and forward RL learns the learner's policy. Every condition, "
    "method and repetition of a domain runs as one batched JAX program; the run prints its tables beside the "
    "paper's and writes them, results.json and the figures into Hydra's run directory."
)
EXAMPLES = (
    ("jaxal domain=grid3d2d", "Tables I and II, Fig. 2 (the paper's settings)"),
    ("jaxal domain=grid3d2d experiment=table3", "Table III: policy loss against the number of paired samples"),
    ("jaxal domain=linkarms experiment.n_reps=5 experiment.seed=1", "Table IV, 5 repetitions, another seed"),
    ("jaxal -m +sweep=seeds", "a multirun (one job per seed); then python -m jaxal.collect <its folder>"),
    ("jaxal domain=mc2pendulum --cfg job", "print the composed config, run nothing"),
    ("python -m jaxal.reproduce --quick", "every table and figure at tiny sizes, with REPORT.md"),
)


def version_text() -> str:
    """``jaxal --version``: jaxal's version, then JAX's and the rest of the stack (from the installed metadata: no
    JAX start-up)."""
    import importlib.metadata as md
    import platform

    from jaxal.version import __version__

    def version(name: str) -> str:
        try:
            return md.version(name)
        except md.PackageNotFoundError:
            return "not installed"

    stack = ", ".join(f"{name} {version(name)}" for name in ("jax", "jaxlib", "hydra-core"))
    return f"jaxal {__version__}\n{stack}, Python {platform.python_version()}"


def _summary(module: str) -> str:
    """The first line of a module's docstring, read from its source without importing it ("" if unknown)."""
    import ast
    import importlib.util

    try:
        spec = importlib.util.find_spec(module)
        if spec is None or not spec.origin or not spec.origin.endswith(".py"):
            return ""
        with open(spec.origin, encoding="utf-8") as fh:
            doc = ast.get_docstring(ast.parse(fh.read())) or ""
    except (ImportError, OSError, SyntaxError, ValueError):
        return ""
    return doc.strip().splitlines()[0].rstrip(".") if doc.strip() else ""


def domain_lines() -> list[str]:
    """One line per registered domain (built-in or an installed plug-in): its name, the package that provides it
    and the first line of its module's docstring."""
    from jaxal import registry

    lines = []
    for name in registry.names():
        ep = registry.entry_points()[name][0]
        package = registry._distribution(ep) or registry.DISTRIBUTION  # noqa: SLF001 - the same module's helper
        summary = _summary(ep.module)
        lines.append(f"  {name:<14} ({package}){': ' + summary if summary else ''}")
    return lines


def help_header() -> str:
    """What ``jaxal --help`` prints before Hydra's own help: a description, the domains, examples."""
    import textwrap

    width = 100
    examples = [f"  {cmd}\n      {what}" for cmd, what in EXAMPLES]
    return "\n".join([
        textwrap.fill(DESCRIPTION, width),
        "",
        "Domains (domain=<name>; plug-ins register through the entry-point group jaxal.domains, docs/domains.md):",
        *domain_lines(),
        "",
        "Examples:",
        *examples,
        "",
        "Any key of the configuration below is an override (key=value); 'jaxal domain=<name> --help' shows that "
        "domain's keys.",
        "Shell completion: eval \"$(jaxal -sc install=bash)\" (docs/sweeps.md). Version: jaxal --version.",
        "",
        "-" * width,
    ])


def print_version_or_help(argv: list[str]) -> bool:
    """``--version``: print ``version_text`` and return True (nothing else runs; Hydra's own ``--version`` would
    name only Hydra). ``--help``: print ``help_header`` and return False, so Hydra's help follows."""
    if "--version" in argv:
        print(version_text(), flush=True)
        return True
    if "--help" in argv or "-h" in argv:
        print(help_header(), flush=True)
    return False


def main() -> None:
    """``jaxal`` / ``python -m jaxal``: Hydra's command line, whole (``--help``, ``--info``, ``--cfg``, ``-sc``,
    sweeps), with one-line errors for unknown options and keys."""
    from hydra._internal.utils import get_args_parser  # the parser hydra.main itself uses

    if print_version_or_help(sys.argv[1:]):
        return
    args = get_args_parser().parse_args(sys.argv[1:])
    if args.shell_completion:
        from jaxal import registry

        domains = registry.names()  # completion lists every domain's keys: each one's YAML on the search path
    else:
        domains = precheck_groups(args.overrides)
        precheck_overrides(args.overrides, domains)
    add_domain_configs(domains)
    register_sweeper(args.multirun, args.overrides)
    watch_interrupts()
    try:
        _hydra_main()
    except KeyboardInterrupt:
        exit_interrupted()
    if FailedJobs.sweep_dir is not None:
        print(f"jaxal: multirun written to {FailedJobs.sweep_dir}; its tables in one file: "
              f"python -m jaxal.collect {FailedJobs.sweep_dir}", flush=True)
    if FailedJobs.failed:
        print(f"jaxal: error: {failed_jobs_line(FailedJobs.failed)}", file=sys.stderr, flush=True)
        sys.exit(EXIT_JOBS_FAILED)
