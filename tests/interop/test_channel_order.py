"""A real-time input sent before a TCP request must take effect before it.

The vendor driver changes modes over TCP while its daemon keeps streaming robot inputs over
UDP in the old modes. A controller that applies, *after* the mode change, an input that was
sent *before* it latches robot_input_mode_mismatch (14) — which the driver then raises from
whatever call comes next. On a host under CPU load this is what the vendor driver runs into
against the emulator: the emulator's replies occasionally take longer than the driver's 1 ms
receive timeout, the driver sends again, a few inputs queue up in the UDP socket, and
asyncio reads one datagram per loop iteration while the TCP request is handled within one
or two, so the TCP request overtakes inputs that arrived before it.

This test makes that deterministic without the vendor driver: a hand-rolled session sends
three robot inputs in the current modes and, right behind them, the TCP mode change.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator

import pytest
from interop_harness import Emulator, RawClient

from protocol.wire import (
    ConfigurationAddress,
    ErrorState,
    JointInput,
    Mode,
    RobotInput,
    SetConfigurationRequest,
    StatusReply,
    decode_robot_output,
    encode_udp_request,
)

pytestmark = pytest.mark.interop

QUEUED = 3
"""Inputs in flight when the mode change is sent (the driver, waiting 1 ms per reply)."""


def hold(mode: Mode) -> bytes:
    joint = JointInput.position_command(0.0) if mode == Mode.POSITION else JointInput(mode)
    return encode_udp_request(RobotInput((joint,) * 7))


@pytest.fixture
def endpoint() -> Iterator[socket.socket]:
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    udp.settimeout(2.0)
    yield udp
    udp.close()


def test_inputs_sent_before_a_mode_change_are_applied_before_it(
    emulator: Emulator, endpoint: socket.socket
) -> None:
    target = (emulator.ip, 50000)
    with RawClient(emulator.ip) as raw:
        raw.handshake(endpoint)
        mode = Mode.POSITION
        assert raw.request(
            SetConfigurationRequest(ConfigurationAddress.MODES, (mode,) * 7)
        ) == StatusReply(ErrorState.NONE)
        for _ in range(5):
            new = Mode.VELOCITY if mode == Mode.POSITION else Mode.POSITION
            for _ in range(QUEUED):
                endpoint.sendto(hold(mode), target)
            raw.request(SetConfigurationRequest(ConfigurationAddress.MODES, (new,) * 7))
            mode = new
            states = [decode_robot_output(endpoint.recv(2048)).error_state for _ in range(QUEUED)]
            endpoint.sendto(hold(mode), target)
            states.append(decode_robot_output(endpoint.recv(2048)).error_state)
            assert states == [ErrorState.NONE] * (QUEUED + 1), (
                f"inputs sent before the switch to {mode.name.lower()} were applied after it: "
                f"{emulator.status()['error_information']}"
            )
