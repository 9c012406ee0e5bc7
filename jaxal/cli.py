"""``python -m jaxal``: Hydra config -> validated settings -> one batched run -> files under Hydra's run dir.

Bad input stops before any work with ONE line naming the key, the value and what is allowed (exit code 2).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

import hydra
from hydra.core.config_search_path import ConfigSearchPath
from hydra.core.config_store import ConfigStore
from hydra.plugins.search_path_plugin import SearchPathPlugin
from omegaconf import DictConfig, OmegaConf

from jaxal import config
from jaxal.paths import CONFIG_DIR, SWEEPS_DIR  # the installed package's copies, or the checkout's folders

EXIT_BAD_CONFIG = 2
EXIT_INTERRUPTED = 130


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


def chosen_domains(argv: list[str]) -> list[str]:
    """The domains a command line runs: those of its last ``domain=`` (``a,b`` in a multirun), else the default."""
    domains = [_default_domain()]
    for arg in argv:
        if arg.startswith("domain="):
            domains = arg.split("=", 1)[1].strip("[]").split(",")
    return domains


def _default_domain() -> str:
    for item in OmegaConf.load(os.path.join(CONFIG_DIR, "config.yaml")).get("defaults", []):
        if isinstance(item, DictConfig) and "domain" in item:
            return str(item["domain"])
    return "grid3d2d"


def precheck_overrides(argv: list[str]) -> None:
    """Override syntax and key names, before Hydra: ``reirl.epsilonn=0.1`` or ``lscde.sigma_grid=[1,`` stop with
    one line and exit code 2 (Hydra's own error would take several lines and exit 1). Keys added with ``+`` are
    left to ``config.load``, which names them too."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import OverrideParseException

    parser = OverridesParser.create()
    parsed = []
    for arg in argv:
        if arg.startswith("-") or not ("=" in arg or arg.startswith("~")):
            continue  # a flag (-m, --cfg job, ...) or a flag's value
        try:
            parsed.extend((arg, o) for o in parser.parse_overrides([arg]))
        except OverrideParseException as err:
            _fail(f"invalid override {arg!r}: {str(err).splitlines()[0]}")
    domains = [_default_domain()]
    for arg, o in parsed:
        if o.key_or_group == "domain" and not o.is_delete():
            domains = arg.split("=", 1)[1].strip("[]").split(",")
    for arg, o in parsed:
        key = o.key_or_group
        if o.is_add() or o.is_force_add() or o.is_delete() or o.package is not None:
            continue
        if key in ("domain", "experiment", "sweep") or key.split(".")[0] == "hydra" or "/" in key:
            continue  # config groups and Hydra's own keys
        problem = config.key_error(key, domains)
        if problem is not None:
            _fail(str(config.ConfigError(key, arg.split("=", 1)[1], problem)))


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
        runner.experiment.cpu_opt_level()  # JAXAL_XLA_CPU_OPT_LEVEL, checked before the build
        return runner.run(settings, resolved, out_dir, t_start)
    except config.ConfigError as err:  # found once JAX knows its devices (experiment.devices)
        _fail(str(err))


def _interrupted() -> None:
    """Ctrl-C: one line and exit code 130, at once. ``os._exit`` skips the interpreter's shutdown, which can crash
    (SIGSEGV) while XLA still compiles on another thread; every output file is written atomically, so nothing
    half-written is left behind under its real name."""
    try:
        print("jaxal: interrupted", file=sys.stderr, flush=True)
        sys.stdout.flush()
    except Exception:  # a closed pipe must not keep the process alive
        pass
    os._exit(EXIT_INTERRUPTED)


def _watch_interrupts(grace_s: float = 1.0) -> None:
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
                _interrupted()

    threading.Thread(target=watch, name="jaxal-interrupt", daemon=True).start()


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="config")
def _hydra_main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    out_dir = HydraConfig.get().runtime.output_dir
    try:
        run(cfg, out_dir)
    except KeyboardInterrupt:
        _interrupted()


def main() -> None:
    precheck_groups(sys.argv[1:])
    precheck_overrides(sys.argv[1:])
    add_domain_configs(chosen_domains(sys.argv[1:]))
    _watch_interrupts()
    try:
        _hydra_main()
    except KeyboardInterrupt:
        _interrupted()
