"""The interop suite's harness: the emulator as a real daemon (`harness.process`), the
vendor driver beside it.

`trossen_arm` is imported lazily here; each test module calls `pytest.importorskip`. The
fixtures that use all this live in conftest.py.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.process import (
    REPO,
    START_TIMEOUT_S,
    STOP_TIMEOUT_S,
    Emulator,
    launch,
    shutdown,
    wait_until,
)
from harness.raw_client import RawClient

__all__ = [
    "REPO",
    "START_TIMEOUT_S",
    "STOP_TIMEOUT_S",
    "Arm",
    "Emulator",
    "RawClient",
    "launch",
    "older_driver_python",
    "shutdown",
    "wait_until",
]


def older_driver_python(line: str) -> Path:
    """The interpreter of the older vendor driver `line` ("1.9", "1.10"), whose environment is
    named for the one running the tests: `.venv-driver-1.10` beside `.venv`,
    `.venv-py3.12-driver-1.10` beside `.venv-py3.12` (the Makefile builds them)."""
    venv = Path(sys.prefix).name if sys.prefix != sys.base_prefix else ".venv"
    return REPO / f"{venv}-driver-{line}" / "bin" / "python"


CONFIGURE_TIMEOUT_S = 5.0


@dataclass
class Arm:
    """A configured vendor driver and the emulator it talks to."""

    driver: Any
    emu: Emulator

    def configure(self, clear_error: bool = False) -> None:
        import trossen_arm as ta

        self.driver.configure(
            ta.Model.wxai_v0,
            ta.StandardEndEffector.wxai_v0_follower,
            self.emu.ip,
            clear_error,
            CONFIGURE_TIMEOUT_S,
        )

    def recover(self) -> None:
        """`configure(clear_error=True)`; configure on a configured driver is a no-op (the
        driver warns "cannot be configured again"), so cleanup first — as clear_error() does."""
        self.driver.cleanup()
        self.configure(clear_error=True)

    def settled(self, datagrams: int = 20) -> str:
        """Wait until the emulator has taken `datagrams` more real-time inputs (so any input
        the driver sent before the last TCP request has been applied), or has latched an
        error (after which the driver's daemon stops sending); the error state."""
        start = self.emu.counters()["udp_received"]

        def done() -> str | None:
            status = self.emu.status()
            if status["error_state"] != "none":
                return str(status["error_state"])
            return "none" if status["counters"]["udp_received"] >= start + datagrams else None

        return wait_until(done, 2.0, f"{datagrams} more datagrams from the driver")

    def driver_error(self, timeout: float = 2.0) -> str:
        """Poll the driver until its daemon's exception surfaces; the message."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                self.driver.get_all_positions()
            except RuntimeError as exc:
                return str(exc)
            time.sleep(0.002)
        raise AssertionError(f"the driver raised nothing within {timeout:g} s")

    def switch(self, call: Callable[[], object]) -> None:
        """Run a mode switch (`call`) and check that no input sent before it, applied after
        it, latched robot_input_mode_mismatch (the controller sees its channels in order)."""
        try:
            call()
            state = self.settled()
            message = "" if state == "none" else self.driver_error()
        except RuntimeError as exc:  # the driver may rethrow it from the switch itself
            message = str(exc)
        if message:
            raise AssertionError(f"mode switch failed: {message}")

    def move_to(self, pose: list[float], goal_time: float = 1.5) -> None:
        """Position mode on every joint, then a blocking move of the arm joints to `pose`."""
        import trossen_arm as ta

        self.switch(lambda: self.driver.set_all_modes(ta.Mode.position))
        self.driver.set_arm_positions(pose, goal_time, True)
