"""Logging set-up: one compact line per record, journald-friendly.

Under systemd (``$JOURNAL_STREAM`` set) journald stamps each line itself, so the time is
left out and the level becomes a syslog ``<N>`` prefix that journald understands.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import TextIO

_SYSLOG_PRIORITY = {"DEBUG": 7, "INFO": 6, "WARNING": 4, "ERROR": 3, "CRITICAL": 2}


class _JournalFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        prio = _SYSLOG_PRIORITY.get(record.levelname, 6)
        return f"<{prio}>{super().format(record)}"


def under_journald() -> bool:
    return bool(os.environ.get("JOURNAL_STREAM"))


def setup_logging(
    verbosity: int = 0,
    level: str = "info",
    timestamps: str = "auto",
    stream: TextIO | None = None,
) -> None:
    """Configure the ``edgeloc`` logger; ``-v`` (verbosity ≥ 1) forces debug."""
    journal = under_journald()
    stamp = timestamps == "always" or (timestamps == "auto" and not journal)
    fmt = ("%(asctime)s.%(msecs)03d " if stamp else "") + "%(levelname).1s %(name)s: %(message)s"
    formatter_cls = _JournalFormatter if journal else logging.Formatter
    handler = logging.StreamHandler(stream or sys.stderr)
    handler.setFormatter(formatter_cls(fmt, datefmt="%H:%M:%S"))
    logger = logging.getLogger("edgeloc")
    logger.handlers[:] = [handler]
    logger.propagate = False
    logger.setLevel(logging.DEBUG if verbosity > 0 else getattr(logging, level.upper()))
