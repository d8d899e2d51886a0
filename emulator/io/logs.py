"""Structured, rate-limited logging: a flood of bad datagrams must not flood the log."""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from typing import Any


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


def configure_logging(level: str = "info", json_lines: bool = True) -> None:
    handler = logging.StreamHandler()
    handler.setFormatter(
        JsonFormatter()
        if json_lines
        else logging.Formatter("%(asctime)s %(levelname)s %(name)s %(message)s")
    )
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
