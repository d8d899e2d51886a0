"""Hardening tests: the fast versions of `python -m soak`.

They import `fuzz` and `soak` from the repository root (pytest's `pythonpath`), and the
emulator's process harness through `soak.daemon`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from soak.daemon import Emulator


@pytest.fixture
def launch_emulator() -> Iterator[Callable[..., Emulator]]:
    """Factory: `launch_emulator("--plant", "double-integrator")` → a subprocess daemon on a
    fresh loopback address; stopped at teardown (SIGINT; SIGKILL if it does not stop)."""
    from soak.daemon import kill, launch, shutdown

    started: list[Emulator] = []

    def start(*args: str) -> Emulator:
        emu = launch(*args)
        started.append(emu)
        return emu

    yield start
    for emu in reversed(started):
        if emu.stopped is None and emu.alive:
            try:
                shutdown(emu)
            except AssertionError:
                kill(emu)
                raise
