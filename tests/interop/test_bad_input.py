"""Bad input never crashes the daemon, and never moves an arm a driver is holding.

Real-time datagrams are only accepted from the endpoint the TCP handshake named; anything
else is dropped before parsing (counted as `udp_foreign`). So hostile datagrams are sent twice:
as a stranger while the vendor driver regulates (nothing may change), and as the endpoint of
a hand-rolled session (each is answered; malformed ones are counted as `udp_malformed`). On
TCP the controller takes one client at a time: a second one is refused, and hostile frames
go over fresh connections while no driver is connected.
"""

from __future__ import annotations

import random
import socket
from collections.abc import Callable, Iterator

import msgpack
import pytest
from interop_harness import Arm, Emulator, RawClient, wait_until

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
    robot_input_size,
)

ta = pytest.importorskip(
    "trossen_arm", reason="vendor driver trossen_arm not importable (no wheel for this platform)"
)

pytestmark = pytest.mark.interop

POSE = [0.3, 0.8, 0.8, 0.2, -0.2, 0.3]
ELSEWHERE = [0.8, 1.0, 0.6, 0.0, 0.0, 0.0]
SEED = 20261212
BURST = 20
"""Datagrams sent before waiting for the daemon to count them (kernel buffers are finite)."""


def position_input(arm_positions: list[float]) -> bytes:
    return encode_udp_request(
        RobotInput(tuple(JointInput.position_command(p) for p in [*arm_positions, 0.0]))
    )


def hostile_datagrams(seed: int = SEED, n_random: int = 300) -> dict[str, list[bytes]]:
    """Truncated, oversized, random, a mode byte of 9, and well-formed commands."""
    rng = random.Random(seed)
    valid = position_input(ELSEWHERE)
    assert len(valid) == robot_input_size() == 113
    mode9 = bytearray(valid)
    mode9[1] = 9  # joint 0's mode byte
    return {
        "truncated": [b"", b"\x00", valid[:50], valid[:-1]],
        "oversized": [
            valid + bytes(2000 - len(valid)),  # a robot input with a 1887-byte tail
            b"\x00" + rng.randbytes(1999),  # set_robot_input, random body
            b"\x01" + rng.randbytes(1999),  # get_robot_output with a body it must not have
        ],
        "random": [rng.randbytes(rng.randrange(0, 300)) for _ in range(n_random)],
        "mode9": [bytes(mode9)],
        "well_formed": [valid, b"\x01"],
    }


@pytest.fixture
def stranger() -> Iterator[socket.socket]:
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    yield udp
    udp.close()


def reached(arm: Arm, goal: list[float]) -> bool:
    limits = arm.driver.get_joint_limits()
    q = arm.driver.get_arm_positions()
    return all(abs(q[j] - goal[j]) <= limits[j].position_tolerance for j in range(6))


# --- UDP -------------------------------------------------------------------------------------


def test_foreign_datagrams_are_dropped_while_the_driver_regulates(
    emulator: Emulator, connect: Callable[..., Arm], stranger: socket.socket
) -> None:
    arm = connect(emulator)
    driver = arm.driver
    arm.move_to(POSE)
    # The move's end is not yet rest (the unmodelled payload): wait until the arm holds still.
    wait_until(
        lambda: max(abs(v) for v in driver.get_arm_velocities()) < 1e-3, 3.0, "the arm to settle"
    )
    held = list(driver.get_arm_positions())
    before = emulator.status()
    batch = [d for group in hostile_datagrams().values() for d in group]

    sent = before["counters"]["udp_foreign"]
    for i in range(0, len(batch), BURST):  # bursts, so the socket buffer never overflows
        for datagram in batch[i : i + BURST]:
            stranger.sendto(datagram, (emulator.ip, 50000))
        sent += len(batch[i : i + BURST])
        wait_until(
            lambda sent=sent: emulator.counters()["udp_foreign"] >= sent,
            5.0,
            f"foreign datagrams {i}..{i + BURST} to be counted",
        )

    after = emulator.status()
    print(f"udp: {len(batch)} foreign datagrams; counters {after['counters']}")
    assert after["counters"]["udp_foreign"] == before["counters"]["udp_foreign"] + len(batch)
    assert after["counters"]["udp_malformed"] == before["counters"]["udp_malformed"]
    assert after["firmware"]["rejected_inputs"] == before["firmware"]["rejected_inputs"]
    assert after["error_state"] == "none"
    stranger.setblocking(False)
    with pytest.raises(BlockingIOError):
        stranger.recv(2048)  # a stranger gets no robot output
    # The well-formed foreign command to ELSEWHERE did nothing: the driver's target holds.
    assert max(abs(a - b) for a, b in zip(driver.get_arm_positions(), held, strict=True)) < 0.005
    assert emulator.alive
    arm.move_to(ELSEWHERE)
    assert wait_until(lambda: reached(arm, ELSEWHERE), 2.0, "the driver's next move")
    driver.cleanup()


def test_malformed_datagrams_from_the_endpoint_are_answered_and_counted(
    emulator: Emulator, connect: Callable[..., Arm], stranger: socket.socket
) -> None:
    """As the handshake's endpoint: every datagram gets a robot output; truncated and oversized
    ones change nothing; mode 9 latches invalid_mode; random ones cannot displace that first
    error; clearing it over TCP restores the controller for the vendor driver."""
    groups = hostile_datagrams()
    port = (emulator.ip, 50000)
    with RawClient(emulator.ip) as raw:
        raw.handshake(stranger)
        modes = SetConfigurationRequest(ConfigurationAddress.MODES, (Mode.POSITION,) * 7)
        assert raw.request(modes) == StatusReply(ErrorState.NONE)
        stranger.settimeout(2.0)

        def answers(datagrams: list[bytes]) -> list[ErrorState]:
            states = []
            for datagram in datagrams:
                stranger.sendto(datagram, port)
                states.append(decode_robot_output(stranger.recv(2048)).error_state)
            return states

        base = emulator.counters()
        harmless = groups["truncated"] + groups["oversized"]
        assert answers(harmless) == [ErrorState.NONE] * len(harmless)
        assert emulator.counters()["udp_malformed"] == base["udp_malformed"] + len(harmless)
        assert answers(groups["mode9"]) == [ErrorState.INVALID_MODE]
        states = answers(groups["random"])
        assert set(states) == {ErrorState.INVALID_MODE}, "only the first error is latched"
        counters = emulator.counters()
        print(f"udp from the endpoint: counters {counters}")
        assert counters["udp_malformed"] > base["udp_malformed"] + len(harmless)

        clear = SetConfigurationRequest(ConfigurationAddress.ERROR_STATE, ErrorState.NONE)
        assert raw.request(clear) == StatusReply(ErrorState.NONE)
    assert emulator.status()["endpoint"] is None, "the session's endpoint is forgotten"
    assert emulator.alive

    arm = connect(emulator)
    arm.move_to(POSE)
    assert wait_until(lambda: reached(arm, POSE), 2.0, "a move after the hostile session")
    arm.driver.cleanup()


# --- TCP -------------------------------------------------------------------------------------


def test_a_second_tcp_client_is_refused_without_disturbing_the_first(
    emulator: Emulator, connect: Callable[..., Arm]
) -> None:
    arm = connect(emulator)
    arm.move_to(POSE)
    with RawClient(emulator.ip) as second:
        assert second.closed_by_peer(), "the controller takes one TCP client at a time"
    assert emulator.counters()["tcp_refused"] == 1
    assert arm.driver.get_error_information() == "No error"
    arm.move_to(ELSEWHERE)
    assert wait_until(lambda: reached(arm, ELSEWHERE), 2.0, "the first client's next move")
    arm.driver.cleanup()


def test_hostile_tcp_frames_never_crash_the_daemon(
    emulator: Emulator, connect: Callable[..., Arm]
) -> None:
    """Before any driver connects: an oversized length prefix (the stream cannot be trusted
    after it, so the connection is closed), unknown configuration addresses (answered with
    the single byte 13), and seeded random frames. Then the vendor driver gets the documented
    error (the latched invalid_configuration_address) and recovers with clear_error."""
    with RawClient(emulator.ip) as raw:
        raw.sock.sendall(b"\xff\xff" + bytes(64))
        assert raw.closed_by_peer()
    assert emulator.counters()["tcp_malformed"] == 1

    with RawClient(emulator.ip) as raw:
        for payload in (b"\x03\x0e", b"\x03\xff", b"\x02\x0e\x00"):  # get 14, get 255, set 14
            raw.send_payload(payload)
            assert raw.recv_payload() == bytes([ErrorState.INVALID_CONFIGURATION_ADDRESS])

    rng = random.Random(SEED)
    reconnects = 0
    raw = RawClient(emulator.ip)
    try:
        for _ in range(200):
            command = rng.randrange(7) if rng.random() < 0.5 else rng.randrange(256)
            payload = bytes([command]) + rng.randbytes(rng.randrange(0, 64))
            raw.send_payload(payload)
            reply = raw.recv_payload()
            assert reply is not None, f"no reply to {payload.hex(' ')}"
            if command == 6:  # a reboot closes the connection (see the xfail below)
                reconnects += 1
                raw.close()
                raw = RawClient(emulator.ip)
    finally:
        raw.close()
    counters = emulator.counters()
    print(f"tcp: 200 random frames, all answered, {reconnects} reconnects; counters {counters}")
    assert counters["tcp_malformed"] > 1
    assert counters["tcp_refused"] == 0
    assert emulator.alive

    driver = ta.TrossenArmDriver()
    with pytest.raises(RuntimeError, match="Invalid configuration address"):
        driver.configure(
            ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_follower, emulator.ip, False, 5.0
        )
    driver.cleanup()
    arm = connect(emulator, clear_error=True)
    assert arm.driver.get_error_information() == "No error"
    arm.move_to(POSE)
    assert wait_until(lambda: reached(arm, POSE), 2.0, "a move after the hostile frames")
    arm.driver.cleanup()


def test_garbage_on_the_lab_port_is_answered(emulator: Emulator) -> None:
    for message in (msgpack.packb({"op": "no_such_op"}), msgpack.packb([1, 2, 3])):
        with socket.create_connection(("127.0.0.1", emulator.lab_port), timeout=2.0) as s:
            s.sendall(message)
            reply = msgpack.unpackb(s.recv(65536), raw=False)
            assert reply["ok"] is False and reply["error"]
    with socket.create_connection(("127.0.0.1", emulator.lab_port), timeout=2.0) as s:
        s.sendall(b"\xc1")  # a byte msgpack never uses: the stream is closed after the error
        reply = msgpack.unpackb(s.recv(65536), raw=False)
        assert reply["ok"] is False
    assert emulator.status()["error_state"] == "none"


def test_a_malformed_reboot_request_is_not_a_reboot(emulator: Emulator) -> None:
    with RawClient(emulator.ip) as raw:
        raw.send_payload(b"\x06\x01\x02")  # reboot takes no argument: WrongLength
        assert raw.recv_payload() == bytes([ErrorState.NONE])
        assert emulator.counters()["tcp_malformed"] == 1
        assert not raw.closed_by_peer(0.5), "the controller did not restart, yet hung up"
