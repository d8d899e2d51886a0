"""Structured, rate-limited logging: a flood of bad datagrams must not flood the log.

Two formats: JSON lines for machines (a supervisor, a log shipper, the tests), and a readable
line for a person at a terminal. `default_log_format` picks JSON only when stderr is not a
terminal, so `python -m emulator` in a shell reads well and under systemd or docker it parses.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from dataclasses import dataclass, field
from typing import Any, TextIO

LOG_FORMATS = ("text", "json")


class JsonFormatter(logging.Formatter):
    """One JSON object per line: time, level, logger, event, message, and any extras."""

    def format(self, record: logging.LogRecord) -> str:
        entry: dict[str, Any] = {
            "t": round(record.created, 6),
            "level": record.levelname.lower(),
            "logger": record.name,
            "event": getattr(record, "event", ""),
            "msg": record.getMessage(),
        }
        if record.exc_info:
            entry["exc"] = self.formatException(record.exc_info)
        for key in ("arm", "suppressed"):
            if hasattr(record, key):
                entry[key] = getattr(record, key)
        return json.dumps(entry)


class TextFormatter(logging.Formatter):
    """`14:03:07.125 WARNING  emulator 127.0.0.1  message`: local time to the millisecond.

    The arm's address is the column that tells several arms of one daemon apart; a line that
    concerns no arm (the daemon's own) leaves it out.
    """

    def format(self, record: logging.LogRecord) -> str:
        clock = time.strftime("%H:%M:%S", time.localtime(record.created))
        arm = getattr(record, "arm", "")
        line = (
            f"{clock}.{int(record.msecs):03d} {record.levelname:<8} {record.name}"
            f"{' ' + str(arm) if arm else ''}  {record.getMessage()}"
        )
        if record.exc_info:
            line += "\n" + self.formatException(record.exc_info)
        return line


def default_log_format(stream: TextIO | None = None) -> str:
    """`text` when `stream` (default stderr) is a terminal, else `json`."""
    stream = sys.stderr if stream is None else stream
    try:
        return "text" if stream.isatty() else "json"
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return "json"


def configure_logging(level: str = "info", fmt: str | None = None) -> None:
    """One stderr handler on the root logger; `fmt` "text" or "json" (None: the default)."""
    fmt = default_log_format() if fmt is None else fmt
    if fmt not in LOG_FORMATS:
        raise ValueError(f"log format {fmt!r}: expected one of {', '.join(LOG_FORMATS)}")
    handler = logging.StreamHandler()
    handler.setFormatter(JsonFormatter() if fmt == "json" else TextFormatter())
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())


@dataclass
class RateLimitedLog:
    """At most `burst` lines per event key per `window_s`; the rest are counted and summarised."""

    logger: logging.Logger
    arm: str = ""
    burst: int = 5
    window_s: float = 1.0
    clock: Any = time.monotonic
    _windows: dict[str, tuple[float, int, int]] = field(default_factory=dict)

    def _emit(self, level: int, event: str, msg: str, *args: Any, exc_info: bool = False) -> None:
        now = self.clock()
        start, count, suppressed = self._windows.get(event, (now, 0, 0))
        if now - start >= self.window_s:
            if suppressed:
                self.logger.log(
                    level,
                    "%d more '%s' events suppressed",
                    suppressed,
                    event,
                    extra={"event": event, "arm": self.arm, "suppressed": suppressed},
                )
            start, count, suppressed = now, 0, 0
        if count < self.burst:
            self.logger.log(
                level, msg, *args, exc_info=exc_info, extra={"event": event, "arm": self.arm}
            )
            count += 1
        else:
            suppressed += 1
        self._windows[event] = (start, count, suppressed)

    def emit(self, level: int, event: str, msg: str) -> None:
        """One line the core queued (already formatted: no arguments)."""
        self._emit(level, event, "%s", msg)

    def info(self, event: str, msg: str, *args: Any) -> None:
        self._emit(logging.INFO, event, msg, *args)

    def warning(self, event: str, msg: str, *args: Any) -> None:
        self._emit(logging.WARNING, event, msg, *args)

    def exception(self, event: str, msg: str, *args: Any) -> None:
        """An unexpected failure, with its traceback (rate-limited like the rest)."""
        self._emit(logging.ERROR, event, msg, *args, exc_info=True)
