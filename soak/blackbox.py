"""Black-box fuzzing of a live daemon: mutated captures over UDP, TCP and the lab port.

Per batch: datagrams from the handshake's endpoint (each must be answered with a robot output
that decodes), datagrams from a stranger (none may be answered, each must be counted as
`udp_foreign`), configuration frames (each clean frame must be answered; a corrupted length
prefix ends the connection by our hand) and lab messages (each on its own connection, which
must end). After each batch the daemon must be alive and answer `status`; every
`probe_every` batches a legitimate client (`client.driver.ArmDriver`) must connect, command
the arm and get an error-free output.

Findings: `crash` (the daemon process died), `hang` (no answer within the deadline: lab,
datagram or frame), `dropped` (a request whose connection was closed without a reply, other
than a reboot or an oversized frame, which the daemon closes by design), `answered_stranger`
(a robot output sent to a non-handshaken source) and `legit_failed`.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import socket
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from client.driver import ArmDriver
from fuzz.mutate import Mutator
from fuzz.seeds import captures, lab_messages
from protocol.wire import (
    MAX_FRAME,
    ConfigurationAddress,
    ErrorState,
    JointInput,
    Mode,
    RobotInput,
    SetConfigurationRequest,
    decode_robot_output,
    decode_udp_request,
)

from .daemon import Emulator, LabTimeout, RawClient, lab_call

UDP_PORT = 50000
WINDOW = 32
"""Datagrams in flight before their replies are read (kernel buffers are finite)."""
REPLY_TIMEOUT_S = 2.0
REBOOT = b"\x06"
LATE_S = 5.0
"""How much longer a datagram's reply is waited for before it counts as never sent."""
RECENT = 40
"""Frames kept to report with a hang: the one that timed out may only be its victim."""


@dataclass
class BlackBoxResult:
    plant: str
    seconds: float = 0.0
    batches: int = 0
    udp_endpoint: int = 0
    udp_answered: int = 0
    udp_foreign: int = 0
    foreign_counted: int = 0
    tcp_frames: int = 0
    tcp_answered: int = 0
    tcp_closed_by_design: int = 0
    tcp_prefix_corrupted: int = 0
    lab_messages: int = 0
    lab_replies: int = 0
    legit_probes: int = 0
    findings: list[dict[str, Any]] = field(default_factory=list)

    def count(self, kind: str) -> int:
        return sum(f["kind"] == kind for f in self.findings)

    @property
    def crashes(self) -> int:
        return self.count("crash")

    @property
    def hangs(self) -> int:
        return self.count("hang")

    @property
    def inputs(self) -> int:
        return self.udp_endpoint + self.udp_foreign + self.tcp_frames + self.lab_messages

    def as_dict(self) -> dict[str, Any]:
        kinds = (
            "crash",
            "hang",
            "stall",
            "dropped",
            "answered_stranger",
            "legit_failed",
            "unanswered",
        )
        return {
            **{k: v for k, v in self.__dict__.items() if k != "findings"},
            "inputs": self.inputs,
            "finding_counts": {k: self.count(k) for k in kinds},
            "findings": self.findings[:30],
        }


class _Hung(RuntimeError):
    """A batch stopped at a hang it has already reported."""


class _Session:
    """A hand-rolled driver session: TCP (RawClient) plus the UDP endpoint it handshakes."""

    def __init__(self, ip: str) -> None:
        self.ip = ip
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.udp.settimeout(REPLY_TIMEOUT_S)
        self.tcp: RawClient | None = None

    def open(self) -> None:
        if self.tcp is None:
            self.tcp = RawClient(self.ip, timeout=REPLY_TIMEOUT_S)
            self.tcp.handshake(self.udp)

    def close_tcp(self) -> None:
        if self.tcp is not None:
            with contextlib.suppress(OSError):
                self.tcp.close()
            self.tcp = None

    def prepare(self, modes: tuple[Mode, ...]) -> None:
        """A fresh handshake (mutated handshakes may have renamed the endpoint), no error,
        the modes the next datagrams were captured in."""
        self.close_tcp()
        self.open()
        assert self.tcp is not None
        self.tcp.request(SetConfigurationRequest(ConfigurationAddress.ERROR_STATE, ErrorState.NONE))
        self.tcp.request(SetConfigurationRequest(ConfigurationAddress.MODES, modes))

    def close(self) -> None:
        self.close_tcp()
        self.udp.close()


def _modes_of(datagram: bytes) -> tuple[Mode, ...]:
    request = decode_udp_request(datagram)
    assert isinstance(request, RobotInput)
    return request.modes


async def legit_probe(ip: str) -> str | None:
    """A legitimate client's session: None if it worked, else what went wrong."""
    driver = ArmDriver(ip, timeout_s=3.0)
    try:
        await driver.connect(clear_error=True)
        await driver.set_modes((Mode.POSITION,) * 7)
        driver.poll()
        first = await driver.wait_output(2.0)
        q = [j.position for j in first.output.joints]
        driver.send(RobotInput(tuple(JointInput.position_command(x) for x in q)))
        reply = await driver.wait_output(2.0)
        if reply.output.error_state != ErrorState.NONE:
            return f"legitimate command answered with {reply.output.error_state.name}"
        await driver.set_modes((Mode.IDLE,) * 7)
        return None
    except Exception as exc:
        return f"{type(exc).__name__}: {exc}"
    finally:
        await driver.close()


def run_blackbox(
    emu: Emulator,
    plant: str,
    datagrams: int,
    frames: int,
    lab: int,
    batches: int = 20,
    seed: int = 9,
    probe_every: int = 5,
    foreign_pct: float = 20.0,
    max_seconds: float = 600.0,
    record: list[tuple[int, str]] | None = None,
) -> BlackBoxResult:
    """Fuzz `emu` with about `datagrams` + `frames` + `lab` inputs in `batches` batches.

    `record`, if given, receives (batch, frame hex) of every configuration frame sent, so a
    finding can be replayed (`soak.replay`)."""
    c = captures()
    inputs = [d for d in c.udp_inputs if d[0] == 0]
    mut_udp = Mutator([*c.udp_inputs, b"\x01"], seed)
    mut_tcp = Mutator(c.tcp_requests, seed + 1)
    mut_lab = Mutator(lab_messages(), seed + 2)
    rng = random.Random(seed + 3)
    result = BlackBoxResult(plant)
    session = _Session(emu.ip)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    stranger.setblocking(False)
    start = time.monotonic()
    deadline = start + max_seconds

    def finding(kind: str, **info: Any) -> None:
        result.findings.append({"kind": kind, "batch": result.batches, **info})

    try:
        for batch in range(batches):
            if time.monotonic() > deadline:
                break
            result.batches = batch + 1
            share = (datagrams // batches, frames // batches, lab // batches)
            try:
                udp = (session, stranger, share[0], inputs, mut_udp, rng, foreign_pct)
                _udp_batch(emu, *udp, result, finding)
                _tcp_batch(session, share[1], mut_tcp, result, finding, record)
                _lab_batch(emu, share[2], mut_lab, result, finding)
            except _Hung:
                pass  # already reported, with what led to it
            except (LabTimeout, TimeoutError) as exc:
                finding("hang", error=str(exc))
            if not emu.alive:
                finding("crash", error=f"daemon exited with {emu.process.returncode}")
                break
            try:
                _restore(emu, session)
                st = lab_call(emu.lab_port, "status", 2.0)["arms"][0]
                result.foreign_counted = st["counters"]["udp_foreign"]
            except LabTimeout as exc:
                finding("hang", error=str(exc))
                break
            if (batch + 1) % probe_every == 0 or batch == batches - 1:
                session.close_tcp()
                problem = asyncio.run(legit_probe(emu.ip))
                result.legit_probes += 1
                if problem is not None:
                    finding("legit_failed", error=problem)
    finally:
        session.close()
        stranger.close()
        result.seconds = time.monotonic() - start
    if result.foreign_counted < result.udp_foreign:
        finding(
            "unanswered",
            error=f"only {result.foreign_counted} of {result.udp_foreign} foreign datagrams were "
            "counted (the kernel may drop some)",
        )
    return result


def _restore(emu: Emulator, session: _Session) -> None:
    """Undo what the batch may have set: the configuration and EEPROM (mutated
    update_default_eeprom requests persist joint characteristics: a factory reset, as an
    operator would do), then impairment, faults, watchdog and in-flight datagrams (lab)."""
    session.close_tcp()
    with RawClient(emu.ip, timeout=REPLY_TIMEOUT_S) as tcp:
        tcp.request(SetConfigurationRequest(ConfigurationAddress.FACTORY_RESET_FLAG, True))
        tcp.send_payload(REBOOT)
        tcp.recv_payload()
    for op, fields in (
        ("set_impairment", {"impairment": {}, "direction": "both"}),
        ("fault", {"action": "clear", "kind": "all"}),
        ("watchdog", {"action": "hold", "timeout_ms": 100.0}),
        ("reset", {}),
    ):
        lab_call(emu.lab_port, op, 2.0, **fields)


def _udp_batch(
    emu: Emulator,
    session: _Session,
    stranger: socket.socket,
    n: int,
    inputs: list[bytes],
    mut: Mutator,
    rng: random.Random,
    foreign_pct: float,
    result: BlackBoxResult,
    finding: Any,
) -> None:
    base = rng.choice(inputs)
    session.prepare(_modes_of(base))
    target = (emu.ip, UDP_PORT)
    sent = 0
    while sent < n:
        window = []
        for _ in range(min(WINDOW, n - sent)):
            how, data = mut.mutate(base if rng.random() < 0.8 else None)
            if rng.random() * 100 < foreign_pct:
                with contextlib.suppress(BlockingIOError):
                    stranger.sendto(data, target)
                result.udp_foreign += 1
                continue
            session.udp.sendto(data, target)
            window.append((how, data))
            sent += 1
        result.udp_endpoint += len(window)
        for how, data in window:
            try:
                reply = session.udp.recv(4096)
            except TimeoutError:
                _late_reply(emu, session, how, data, finding)
                return
            try:
                decode_robot_output(reply)
                result.udp_answered += 1
            except Exception as exc:
                finding("bad_reply", channel="udp", error=str(exc), reply_hex=reply.hex()[:128])
        try:
            leaked = stranger.recv(4096)
            finding("answered_stranger", reply_hex=leaked.hex()[:128])
        except BlockingIOError:
            pass


def _late_reply(emu: Emulator, session: _Session, how: str, data: bytes, finding: Any) -> None:
    """No reply in REPLY_TIMEOUT_S: a stall (it comes later) or a hang/loss (it never does)."""
    t0 = time.monotonic()
    session.udp.settimeout(LATE_S)
    try:
        session.udp.recv(4096)
        late: float | None = REPLY_TIMEOUT_S + time.monotonic() - t0
    except TimeoutError:
        late = None
    finally:
        session.udp.settimeout(REPLY_TIMEOUT_S)
    st = lab_call(emu.lab_port, "status", 2.0)
    arm = st["arms"][0]
    finding(
        "stall" if late is not None else "hang",
        channel="udp",
        mutation=how,
        input_hex=data.hex()[:512],
        reply_after_s=late,
        send_failed=arm["datagrams"]["send_failed"],
        endpoint=arm["endpoint"],
        ours=list(session.udp.getsockname()),
        counters=arm["counters"],
        in_flight=arm["datagrams"]["in_flight"],
        impairment={"up": arm["uplink"]["impairment"], "down": arm["downlink"]["impairment"]},
        error_state=arm["error_state"],
        lateness_ms_max=st["timing"].get("lateness_ms_max"),
        missed_ticks=st["timing"].get("missed"),
    )


def _tcp_batch(
    session: _Session,
    n: int,
    mut: Mutator,
    result: BlackBoxResult,
    finding: Any,
    record: list[tuple[int, str]] | None = None,
) -> None:
    session.close_tcp()
    recent: deque[str] = deque(maxlen=RECENT)
    for _ in range(n):
        session.open()
        tcp = session.tcp
        assert tcp is not None
        how, payload = mut.mutate()
        kind, data = mut.frame(payload, corrupt_pct=5.0)
        how = f"{how}+{kind}"
        recent.append(data.hex())
        if record is not None:
            record.append((result.batches, data.hex()))
        result.tcp_frames += 1
        try:
            tcp.sock.sendall(data)
        except OSError:
            session.close_tcp()
            continue
        if kind != "frame":
            result.tcp_prefix_corrupted += 1
            session.close_tcp()  # the stream is out of step: end it (waits for the daemon's EOF)
            continue
        try:
            reply = tcp.recv_payload()
        except TimeoutError:
            finding("hang", channel="tcp", mutation=how, recent_frames_hex=list(recent))
            session.close_tcp()
            raise _Hung("no reply to a configuration frame") from None
        if reply is not None:
            result.tcp_answered += 1
            if payload == REBOOT:
                result.tcp_closed_by_design += 1
                session.close_tcp()
            continue
        session.close_tcp()
        if len(payload) > MAX_FRAME:
            result.tcp_closed_by_design += 1
        else:
            finding(
                "dropped",
                channel="tcp",
                mutation=how,
                command=payload[0] if payload else None,
                address=payload[1] if len(payload) > 1 else None,
                input_hex=payload.hex()[:512],
            )


def _lab_batch(emu: Emulator, n: int, mut: Mutator, result: BlackBoxResult, finding: Any) -> None:
    for _ in range(n):
        how, data = mut.mutate()
        result.lab_messages += 1
        try:
            with socket.create_connection(("127.0.0.1", emu.lab_port), timeout=3.0) as s:
                s.sendall(data)
                s.shutdown(socket.SHUT_WR)
                while chunk := s.recv(65536):
                    result.lab_replies += chunk.count(b"\xa2ok")
        except TimeoutError:
            finding("hang", channel="lab", mutation=how, input_hex=data.hex()[:512])
        except ConnectionResetError:
            pass  # the daemon closed with our input unread: allowed after a fatal stream error
