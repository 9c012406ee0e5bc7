"""jaxal's loggers outside a Hydra job (``python -m jaxal.reproduce``, ``python -m jaxal.collect``, a notebook).

Every module logs to ``logging.getLogger(__name__)`` (children of ``jaxal``). Inside ``python -m jaxal`` Hydra's job
logging (configs/hydra/job_logging/jaxal.yaml) sends those lines to the console and jaxal.log; ``setup`` gives the
other entry points the same console lines (``[jaxal] message``; ``[reproduce] ...`` and ``[collect] ...`` for
those commands' own lines) and, optionally, a log file. Other libraries speak from WARNING on only: matplotlib's
font-cache INFO line would otherwise land among the tables.
"""

from __future__ import annotations

import logging
import sys

# Console prefix of a logger's lines; any other jaxal logger prints as [jaxal].
PREFIXES = {"jaxal.reproduce": "reproduce", "jaxal.collect": "collect"}
QUIET = ("matplotlib", "PIL", "absl")  # their INFO lines stay out of the console and the log
FILE_FORMAT = "[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"  # as jaxal.log in a Hydra job


class PrefixFormatter(logging.Formatter):
    """``[jaxal] message`` (or the command's own prefix, ``PREFIXES``), as the CLI's console lines."""

    def format(self, record: logging.LogRecord) -> str:
        record.prefix = PREFIXES.get(record.name, "jaxal")
        return super().format(record)


class _Stdout(logging.StreamHandler):
    """A console handler writing to whatever ``sys.stdout`` is now (a redirected or captured stdout included)."""

    def __init__(self) -> None:
        super().__init__()

    @property
    def stream(self):
        return sys.stdout

    @stream.setter
    def stream(self, value) -> None:  # StreamHandler.__init__ sets it; the property always answers sys.stdout
        pass


def setup(log_file: str | None = None, level: int = logging.INFO) -> logging.Logger:
    """Console lines (stdout) for the ``jaxal`` loggers, and ``log_file`` with times and levels if given; quiets
    ``QUIET``. Idempotent: a second call replaces the handlers it added."""
    root = logging.getLogger("jaxal")
    for handler in [h for h in root.handlers if getattr(h, "jaxal_setup", False)]:
        root.removeHandler(handler)
        handler.close()
    console = _Stdout()
    console.setFormatter(PrefixFormatter("[%(prefix)s] %(message)s"))
    handlers: list[logging.Handler] = [console]
    if log_file is not None:
        file = logging.FileHandler(log_file)
        file.setFormatter(logging.Formatter(FILE_FORMAT))
        handlers.append(file)
    for handler in handlers:
        handler.jaxal_setup = True
        root.addHandler(handler)
    root.setLevel(level)
    root.propagate = False
    for name in QUIET:
        logging.getLogger(name).setLevel(logging.WARNING)
    return root
