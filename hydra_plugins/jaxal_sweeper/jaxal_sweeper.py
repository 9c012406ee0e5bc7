"""Hydra's basic sweeper that runs every job of a sweep, whatever the jobs before it returned.

Hydra captures a job's exception in its ``JobReturn`` (``status`` FAILED, the exception as the return value;
``hydra.core.utils.run_job``), and its basic sweeper re-raises the first one after the batch that holds it: the
batches after it never run, ``on_multirun_end`` is never called, and the multirun ends in a traceback. This sweeper
keeps the failed returns beside the completed ones and goes on, so every job runs; the application reports the
failures itself (jaxal's ``on_multirun_end`` callback: one line naming them, exit code 1).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.utils import JobReturn, JobStatus
from omegaconf import OmegaConf

log = logging.getLogger(__name__)


class JaxalSweeper(BasicSweeper):
    """``BasicSweeper`` (the same ``params``, ``max_batch_size``, job order and numbers) that goes on past a failed
    job. ``failed`` holds the failed jobs' returns once ``sweep`` has run."""

    def __init__(self, max_batch_size: int | None = None, params: dict[str, str] | None = None) -> None:
        super().__init__(max_batch_size=max_batch_size, params=params)
        self.failed: list[JobReturn] = []

    def sweep(self, arguments: list[str]) -> list[Sequence[JobReturn]]:
        # BasicSweeper.sweep (Hydra 1.3) without its `_ = r.return_value`, which raises a failed job's exception.
        assert self.config is not None and self.launcher is not None and self.hydra_context is not None
        params_conf = self._parse_config()
        params_conf.extend(arguments)
        parser = OverridesParser.create(config_loader=self.hydra_context.config_loader)
        self.overrides = self.split_arguments(parser.parse_overrides(params_conf), self.max_batch_size)
        sweep_dir = Path(self.config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        OmegaConf.save(self.config, sweep_dir / "multirun.yaml")
        returns: list[Sequence[JobReturn]] = []
        initial_job_idx = 0
        while not self.is_done():
            batch = self.get_job_batch()
            tic = time.perf_counter()
            self.validate_batch_is_legal(batch)
            log.debug(f"Validated configs of {len(batch)} jobs in {time.perf_counter() - tic:0.2f} seconds")
            results = self.launcher.launch(batch, initial_job_idx=initial_job_idx)
            self.failed += [r for r in results if r.status == JobStatus.FAILED]
            initial_job_idx += len(batch)
            returns.append(results)
        return returns
