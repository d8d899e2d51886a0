"""Fixtures of the LeRobot suite: the LeRobot environment (or the reason it is missing) and
emulator daemons with several arms, stopped at teardown.

The daemons are real `python -m emulator` processes, started and stopped by harness.process.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from lerobot_harness import LeRobot, start_arms

from harness.process import REPO, Emulator, shutdown

VENV = Path(os.environ.get("INERVE_LEROBOT_VENV", REPO / ".venv-lerobot"))
"""Where `make lerobot-venv` builds LeRobot and the plugin; INERVE_LEROBOT_VENV names another."""


def _missing() -> str | None:
    """Why the LeRobot environment cannot be used, or None. The Makefile leaves the reason
    it could not build it beside it (`.venv-lerobot.unavailable`)."""
    if (VENV / ".installed").is_file() and (VENV / "bin" / "lerobot-record").is_file():
        return None
    note = VENV.with_name(VENV.name + ".unavailable")
    if note.is_file() and (reason := note.read_text().strip()):
        return reason
    return f"LeRobot environment not built: no {VENV.name} (make lerobot-venv)"


@pytest.fixture(scope="session")
def lerobot_bin() -> Path:
    reason = _missing()
    if reason is not None:
        pytest.skip(reason)
    return VENV / "bin"


@pytest.fixture
def lerobot(lerobot_bin: Path, tmp_path: Path) -> LeRobot:
    return LeRobot(lerobot_bin, tmp_path)


@pytest.fixture
def arms() -> Iterator[Callable[[int], tuple[Emulator, list[str]]]]:
    """Factory: `arms(2)` → (daemon, its arm addresses in lab order)."""
    started: list[Emulator] = []

    def start(count: int) -> tuple[Emulator, list[str]]:
        emu = start_arms(count)
        started.append(emu)
        reply = emu.lab("status")
        assert reply["ok"], reply
        return emu, [a["ip"] for a in reply["arms"]]

    yield start
    for emu in started:
        shutdown(emu)
