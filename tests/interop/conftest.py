"""Fixtures of the interop suite: emulator daemons and vendor drivers, cleaned up in order.

The machinery (starting a daemon, reading its log, the lab client, the driver wrapper) is in
interop_harness.py; see its docstring for how daemons get their addresses and stop.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

import pytest
from interop_harness import Arm, Emulator, launch, shutdown


@pytest.fixture
def start_emulator() -> Iterator[Callable[..., Emulator]]:
    """Factory: `start_emulator("--payload-kg", "0")` → a running `Emulator`.

    Every instance is stopped with SIGINT at teardown and must exit 0 within one second.
    """
    started: list[Emulator] = []

    def start(*args: str) -> Emulator:
        emu = launch(*args)
        started.append(emu)
        return emu

    yield start
    failures = []
    for emu in reversed(started):
        try:
            shutdown(emu)
        except AssertionError as exc:
            failures.append(str(exc))
    assert not failures, "\n".join(failures)


@pytest.fixture
def emulator(start_emulator: Callable[..., Emulator]) -> Emulator:
    """A default emulator: wxai plant, no payload, firmware 1.11.1, realtime clock."""
    return start_emulator()


@pytest.fixture
def connect(start_emulator: Callable[..., Emulator]) -> Iterator[Callable[..., Arm]]:
    """Factory: `connect(emu)` → an `Arm` with a configured vendor `TrossenArmDriver`.

    It depends on `start_emulator`, so drivers are cleaned up before daemons are stopped.
    """
    import trossen_arm as ta

    arms: list[Arm] = []

    def make(emu: Emulator, clear_error: bool = False) -> Arm:
        arm = Arm(ta.TrossenArmDriver(), emu)
        arms.append(arm)
        arm.configure(clear_error)
        return arm

    yield make
    for arm in arms:
        # Tests call cleanup() themselves; this is the safety net after a failure.
        with contextlib.suppress(RuntimeError):
            arm.driver.cleanup()
