"""The emulator's core as a core: bytes and `now` in, bytes and events out, no socket.

Like aioquic's connection tests, these drive `Station` directly: a handshake and configuration
requests as TCP frames, robot inputs as datagrams, time as an argument (`handle_timer(now)` for
the realtime clock, `run_until(t)` for the virtual one), and read what it would send.
"""

from __future__ import annotations

import math
from ipaddress import IPv4Address

import pytest

from emulator.config import load
from emulator.core import CloseConnection, EndpointChanged, Station
from protocol.lab import ImpairmentSpec, SetImpairmentRequest
from protocol.wire import (
    ConfigurationAddress,
    ErrorState,
    FrameDecoder,
    HandshakeRequest,
    JointInput,
    Mode,
    RebootRequest,
    RobotInput,
    SetConfigurationRequest,
    decode_robot_output,
    encode_tcp_request,
    encode_udp_request,
    frame,
)

DRIVER = ("127.0.0.1", 40000)
PEER = ("127.0.0.1", 5555)
A = ConfigurationAddress


class Wire:
    """One driver's view of a station: its TCP connection and its real-time endpoint."""

    def __init__(self, *flags: str) -> None:
        """`flags` on a daemon that answers at once (the floor of its answer time, which
        `test_reply_delay` covers, would only shift every reply here)."""
        self.station = Station(load(["--arm-ip", "127.0.0.1", "--reply-delay-us", "0", *flags]))
        conn = self.station.tcp_connected(0, PEER)
        assert conn is not None
        self.conn = conn
        self.frames = FrameDecoder()
        self.tcp(HandshakeRequest(IPv4Address(DRIVER[0]), DRIVER[1]))

    def tcp(self, request: object, now: float = 0.0) -> list[bytes]:
        self.station.receive_tcp(self.conn, frame(encode_tcp_request(request)), now)  # type: ignore[arg-type]
        return list(self.frames.feed(self.station.data_to_send(self.conn)))

    def modes(self, *modes: Mode, now: float = 0.0) -> None:
        (reply,) = self.tcp(SetConfigurationRequest(A.MODES, modes), now)
        assert reply == bytes([ErrorState.NONE])

    def send(self, inputs: tuple[JointInput, ...], now: float) -> None:
        self.station.receive_datagram(encode_udp_request(RobotInput(inputs)), DRIVER, now)

    def replies(self):  # type: ignore[no-untyped-def]
        out = self.station.datagrams_to_send()
        assert all(dest == DRIVER for _, _, dest in out)
        return [decode_robot_output(data) for _, data, _ in out]

    def events(self) -> list[object]:
        out = []
        while (event := self.station.next_event()) is not None:
            out.append(event)
        return out


def positions(q: float, gripper: float = 0.0) -> tuple[JointInput, ...]:
    return (
        *(JointInput.position_command(q) for _ in range(6)),
        JointInput.position_command(gripper),
    )


@pytest.mark.parametrize("mode", ["handshake", "source"])
def test_behind_nat_the_first_datagram_from_the_peers_host_is_adopted(mode: str) -> None:
    """Docker's published ports: TCP and UDP both arrive from the gateway, the handshake names
    the driver's own address. By default such datagrams are foreign, as on the controller;
    with `--udp-endpoint source` the first one from the TCP peer's host becomes the endpoint
    (replies go back through the NAT), and another host stays a stranger."""
    gateway, nat_udp = ("172.18.0.1", 33000), ("172.18.0.1", 51234)
    station = Station(load(["--arm-ip", "127.0.0.1", "--clock", "virtual", "--udp-endpoint", mode]))
    conn = station.tcp_connected(0, gateway)
    assert conn is not None
    station.receive_tcp(
        conn, frame(encode_tcp_request(HandshakeRequest(IPv4Address(DRIVER[0]), DRIVER[1]))), 0.0
    )
    station.receive_datagram(b"\x01", ("10.0.0.9", 4000), 0.0)  # another host: never adopted
    station.receive_datagram(b"\x01", nat_udp, 0.0)
    station.receive_datagram(b"\x01", ("172.18.0.1", 51235), 0.0)  # adopted once per handshake
    sent = station.datagrams_to_send()
    arm = station.arms[0]
    if mode == "handshake":
        assert sent == [] and arm.counters.udp_foreign == 3
        return
    assert [dest for _, _, dest in sent] == [nat_udp] and arm.endpoint == nat_udp
    assert arm.counters.udp_foreign == 2
    assert arm.counters.udp_from_endpoint == 1


def test_a_handshake_names_the_endpoint_and_every_datagram_is_answered() -> None:
    w = Wire("--plant", "double-integrator", "--clock", "virtual")
    assert EndpointChanged(0, DRIVER) in w.events()
    w.station.receive_datagram(b"\x01", DRIVER, 0.0)
    (out,) = w.replies()
    assert out.error_state == ErrorState.NONE and out.output_id == 1
    w.station.receive_datagram(b"\x01", ("127.0.0.1", 9), 0.0)  # a stranger
    assert w.replies() == [] and w.station.arms[0].counters.udp_foreign == 1


def test_position_mode_reaches_the_command_on_the_virtual_clock() -> None:
    w = Wire("--plant", "double-integrator", "--clock", "virtual")
    w.modes(*(Mode.POSITION,) * 7)
    for k in range(150):  # 100 Hz host, 1.5 s
        w.send(positions(0.3), k * 0.01)
        w.station.run_until((k + 1) * 0.01)
    w.replies()
    w.station.receive_datagram(b"\x01", DRIVER, w.station.now_s)
    (out,) = w.replies()
    # The shoulder group's cascade (position kp 16, velocity kp 8) on unit inertias has settled;
    # the wrist's (kp 40-80 over velocity kp 1) rings longer on the double integrator.
    assert [j.position for j in out.joints[:3]] == pytest.approx([0.3] * 3, abs=1e-3)


def test_a_nan_latches_robot_input_infinite_until_the_driver_clears_it() -> None:
    w = Wire("--plant", "double-integrator", "--clock", "virtual")
    w.modes(*(Mode.EFFORT,) * 7)
    w.send(tuple(JointInput.effort_command(math.nan if j == 2 else 0.0) for j in range(7)), 0.0)
    assert [o.error_state for o in w.replies()] == [ErrorState.ROBOT_INPUT_INFINITE]
    w.send(tuple(JointInput.effort_command(0.0) for _ in range(7)), 0.001)  # a good one
    assert [o.error_state for o in w.replies()] == [ErrorState.ROBOT_INPUT_INFINITE], "latched"
    fw = w.station.arms[0].firmware
    assert fw.effective_modes() == (Mode.IDLE,) * 7, "an error idles every joint"
    (reply,) = w.tcp(SetConfigurationRequest(A.ERROR_STATE, ErrorState.NONE))
    assert reply == bytes([ErrorState.NONE]) and fw.config.modes == (Mode.IDLE,) * 7


@pytest.mark.parametrize(
    ("datagram", "state"),
    [
        (b"\x07", ErrorState.INVALID_ROBOT_COMMAND),
        (b"\x00" + (b"\x09" + bytes(15)) * 7, ErrorState.INVALID_MODE),
        (encode_udp_request(RobotInput(positions(0.0))), ErrorState.ROBOT_INPUT_MODE_MISMATCH),
    ],
    ids=["command byte", "mode 9", "mode mismatch"],
)
def test_refused_datagrams_are_answered_with_the_error_they_latch(
    datagram: bytes, state: ErrorState
) -> None:
    w = Wire("--plant", "double-integrator", "--clock", "virtual")
    w.modes(*(Mode.EFFORT,) * 7)
    w.station.receive_datagram(datagram, DRIVER, 0.0)
    assert [o.error_state for o in w.replies()] == [state]


def test_the_idle_watchdog_idles_the_joints_after_silence() -> None:
    w = Wire("--plant", "double-integrator", "--clock", "virtual", "--watchdog", "idle")
    w.modes(*(Mode.EFFORT,) * 7)
    w.send(tuple(JointInput.effort_command(0.0) for _ in range(7)), 0.0)
    w.station.run_until(0.05)
    assert w.station.arms[0].firmware.config.modes == (Mode.EFFORT,) * 7
    w.station.run_until(0.2)  # 100 ms of silence (the default) has passed
    assert w.station.arms[0].firmware.config.modes == (Mode.IDLE,) * 7


def test_an_impaired_uplink_delays_and_keeps_order() -> None:
    w = Wire("--plant", "double-integrator", "--clock", "virtual")
    w.station.lab_operation(SetImpairmentRequest(ImpairmentSpec(delay_ms=10.0), "uplink"), 0.0)
    w.station.receive_datagram(b"\x01", DRIVER, 0.0)
    w.station.receive_datagram(b"\x01", DRIVER, 0.001)
    w.station.run_until(0.0099)
    assert w.replies() == [], "held 10 ms on the uplink"
    w.station.run_until(0.0111)
    assert [o.output_id for o in w.replies()] == [1, 2], "released in order, each at its time"


def test_realtime_a_configuration_request_waits_for_the_inputs_sent_before_it() -> None:
    w = Wire("--plant", "double-integrator")  # realtime: time is what handle_timer is told
    w.station.start(0.0)
    w.station.lab_operation(SetImpairmentRequest(ImpairmentSpec(delay_ms=20.0), "uplink"), 0.0)
    w.modes(*(Mode.EFFORT,) * 7, now=0.0)
    w.send(tuple(JointInput.effort_command(1.0) for _ in range(7)), 0.001)
    held = w.tcp(SetConfigurationRequest(A.MODES, (Mode.IDLE,) * 7), 0.002)
    assert held == [], "the mode change waits behind the input on the uplink"
    timer = w.station.get_timer()
    assert timer is not None and timer <= 0.021
    w.station.handle_timer(0.0215)
    assert list(w.frames.feed(w.station.data_to_send(w.conn))) == [bytes([ErrorState.NONE])]
    fw = w.station.arms[0].firmware
    assert fw.stats.inputs == 1 and fw.config.modes == (Mode.IDLE,) * 7


def test_realtime_ticks_follow_the_clock_and_a_stall_is_counted() -> None:
    w = Wire("--plant", "double-integrator")
    w.station.start(10.0)
    assert w.station.get_timer() == 10.0
    w.station.handle_timer(10.0)
    w.station.handle_timer(10.1)  # ticks 10.002 … 10.100 due: 5 run, the rest dropped
    timing = w.station.timing
    assert w.station.arms[0].firmware.stats.ticks == 6
    assert timing.skipped == 45 and timing.missed == 49  # every due tick but the one run last
    assert w.station.get_timer() == pytest.approx(10.102)


def test_a_ticks_steps_are_its_arms_drive_substeps() -> None:
    w = Wire("--plant", "double-integrator", "--arm-ip", "127.0.0.2")  # two arms
    w.station.start(0.0)
    assert len(list(w.station.timer_steps(0.0))) == 2, "one pause per arm, between its substeps"
    assert len(list(w.station.timer_steps(0.0041))) == 4, "two ticks due"


def test_a_datagram_answered_between_a_ticks_steps_is_answered_as_after_the_tick() -> None:
    """The shell answers datagrams between a tick's steps (`timer_steps`): the reply carries
    the sample published at the tick's start and the input takes effect from the next tick,
    exactly as when the datagram is handed in after the tick."""

    def run(mid_tick: bool) -> list[object]:
        w = Wire("--plant", "double-integrator")
        w.station.start(0.0)
        w.modes(*(Mode.EFFORT,) * 7)
        w.station.handle_timer(0.0)
        inputs = tuple(JointInput.effort_command(1.0) for _ in range(7))
        steps = w.station.timer_steps(0.002)
        next(steps)
        if mid_tick:
            w.send(inputs, 0.0021)
        for _ in steps:
            pass
        if not mid_tick:
            w.send(inputs, 0.0021)
        w.station.handle_timer(0.004)  # the input's first tick
        w.station.handle_timer(0.006)
        w.station.receive_datagram(b"\x01", DRIVER, 0.006)
        return w.replies()

    mid, after = run(True), run(False)
    assert mid == after
    assert mid[-1].joints[0].velocity > 0, "the input was applied"


def test_a_reboot_closes_the_connection_and_a_new_manual_ip_moves_the_arm() -> None:
    w = Wire("--plant", "double-integrator", "--clock", "virtual")
    w.tcp(SetConfigurationRequest(A.MANUAL_IP, IPv4Address("127.0.9.9")))
    w.events()
    w.tcp(RebootRequest())
    events = w.events()
    assert any(isinstance(e, CloseConnection) for e in events)
    moves = [e for e in events if type(e).__name__ == "AddressChanged"]
    assert [(m.old, m.new) for m in moves] == [("127.0.0.1", "127.0.9.9")]  # type: ignore[attr-defined]


# --- the floor of the answer time (`--reply-delay-us`) ----------------------------------------


def test_a_datagram_reaches_the_firmware_the_reply_delay_after_it_arrived() -> None:
    w = Wire("--plant", "double-integrator", "--reply-delay-us", "50")
    w.station.start(0.0)
    w.station.handle_timer(0.0)
    w.station.receive_datagram(b"\x01", DRIVER, 0.0005)
    w.station.receive_datagram(b"\x01", DRIVER, 0.0006)
    assert w.replies() == [], "nothing is answered in the wake-up that read it"
    assert w.station.get_timer() == pytest.approx(0.00055), "the first poll, before the tick"
    w.station.handle_timer(0.00055)
    (first,) = w.replies()
    w.station.handle_timer(0.00065)
    (second,) = w.replies()
    assert (first.output_id, second.output_id) == (1, 2), "read in the order they arrived"
    assert w.station.arms[0].status()["datagrams"]["in_flight"] == 0


def test_a_mode_change_waits_for_the_input_sent_before_it_to_be_read() -> None:
    w = Wire("--plant", "double-integrator", "--reply-delay-us", "50")
    w.station.start(0.0)
    w.modes(*(Mode.EFFORT,) * 7, now=0.0)
    w.send(tuple(JointInput.effort_command(1.0) for _ in range(7)), 0.0010)
    assert w.tcp(SetConfigurationRequest(A.MODES, (Mode.IDLE,) * 7), 0.00102) == []
    fw = w.station.arms[0].firmware
    w.station.handle_timer(0.00105)
    assert fw.stats.inputs == 1, "the effort input was read in effort mode, not refused"
    assert list(w.frames.feed(w.station.data_to_send(w.conn))) == [bytes([ErrorState.NONE])]
    assert fw.config.modes == (Mode.IDLE,) * 7
    assert [o.error_state for o in w.replies()] == [ErrorState.NONE]


def test_an_impaired_uplink_adds_its_delay_to_the_reply_delay() -> None:
    w = Wire("--plant", "double-integrator", "--reply-delay-us", "50")
    w.station.start(0.0)
    w.station.handle_timer(0.0)
    w.station.lab_operation(SetImpairmentRequest(ImpairmentSpec(delay_ms=1.0), "uplink"), 0.0)
    w.station.receive_datagram(b"\x01", DRIVER, 0.0003)
    assert w.station.get_timer() == pytest.approx(0.0013)
    w.station.handle_timer(0.0013)
    assert w.replies() == [], "off the link, waiting for the firmware's poll"
    assert w.station.get_timer() == pytest.approx(0.00135)
    w.station.handle_timer(0.00135)
    assert len(w.replies()) == 1


def test_virtual_time_answers_at_once_whatever_the_reply_delay() -> None:
    w = Wire("--plant", "double-integrator", "--clock", "virtual", "--reply-delay-us", "50")
    w.station.receive_datagram(b"\x01", DRIVER, 0.0)
    assert len(w.replies()) == 1, "a lockstep client that waited for time to pass would hang"
