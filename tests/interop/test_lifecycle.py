"""SIGINT and SIGTERM stop the daemon cleanly within one second, even with a driver attached.

Every fixture teardown already checks SIGINT on an idle daemon; here the signal arrives while
the vendor driver is configured and streaming, and afterwards the controller's addresses
must be free again (its sockets were closed, not leaked to a lingering process).
"""

from __future__ import annotations

import contextlib
import signal
import socket
from collections.abc import Callable

import pytest
from interop_harness import STOP_TIMEOUT_S, Arm, Emulator, wait_until

from protocol.wire import TCP_PORT, UDP_PORT

ta = pytest.importorskip(
    "trossen_arm", reason="vendor driver trossen_arm not importable (no wheel for this platform)"
)

pytestmark = pytest.mark.interop


def bindable(ip: str) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp, socket.socket() as tcp:
        tcp.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            udp.bind((ip, UDP_PORT))
            tcp.bind((ip, TCP_PORT))
        except OSError:
            return False
    return True


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_stops_the_daemon_within_a_second(
    emulator: Emulator, connect: Callable[..., Arm], sig: signal.Signals
) -> None:
    arm = connect(emulator)
    arm.move_to([0.0, 0.6, 0.6, 0.0, 0.0, 0.0])
    assert not bindable(emulator.ip)

    code, elapsed = emulator.stop(sig)
    print(f"{sig.name}: exit {code} after {elapsed * 1e3:.0f} ms")
    assert code == 0, emulator.log_text()
    assert elapsed < STOP_TIMEOUT_S
    assert emulator.events("stop"), "the daemon logs its stop"
    wait_until(lambda: bindable(emulator.ip), 1.0, f"{emulator.ip}:50000/50001 to be free")
    with contextlib.suppress(RuntimeError):  # the controller is gone: the driver may complain
        arm.driver.cleanup()


def test_stop_with_a_driver_attached_logs_no_error(
    emulator: Emulator, connect: Callable[..., Arm]
) -> None:
    arm = connect(emulator)
    code, _ = emulator.stop(signal.SIGTERM)
    assert code == 0
    errors = [e for e in emulator.lines if e.get("level") in ("error", "critical")]
    assert not errors, errors[0]["msg"].splitlines()[0]
    with contextlib.suppress(RuntimeError):
        arm.driver.cleanup()
