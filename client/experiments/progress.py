"""A progress bar on stderr, for runs that take minutes (tqdm is not a dependency)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """`progress(label)` marks one unit of work done and shows what runs next.

    Drawn only on a terminal: on a pipe or a file it prints nothing, so logs and JSON stay
    clean. The total is an estimate (a sweep stops at the first delay that diverges); the bar
    never runs past it.
    """

    def __init__(self, total: int, enabled: bool, stream: TextIO = sys.stderr) -> None:
        self.total = max(1, total)
        self.started = 0
        self.enabled = enabled
        self.stream = stream
        self._start = time.monotonic()

    @classmethod
    def auto(cls, total: int, stream: TextIO = sys.stderr) -> Progress:
        return cls(total, stream.isatty(), stream)

    def __call__(self, label: str) -> None:
        """One more unit starts: `label` says which (the previous one is done)."""
        self.started += 1
        self.draw(label)

    def draw(self, label: str, width: int = 24) -> None:
        if not self.enabled:
            return
        shown = min(self.total, max(0, self.started - 1))
        filled = round(width * shown / self.total)
        bar = "█" * filled + "·" * (width - filled)
        elapsed = time.monotonic() - self._start
        line = f"\r\033[K[{bar}] {shown}/{self.total} {elapsed:5.1f}s {label}"
        print(line, end="", file=self.stream, flush=True)

    def finish(self) -> None:
        """Clear the bar's line, so the table starts on a clean one."""
        if self.enabled:
            print("\r\033[K", end="", file=self.stream, flush=True)
