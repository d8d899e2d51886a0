"""Capture golden wire vectors from the unmodified vendor driver.

A small fake controller listens on 127.0.0.1:50001 (TCP) and 127.0.0.1:50000 (UDP),
answers the way a real iNerve controller would, and records every TCP payload and every
distinct UDP datagram with the label of the script step that caused it. The script then
drives the real `trossen_arm.TrossenArmDriver` through every configuration write and every
control mode, so the codec can be tested against bytes the vendor actually produces
rather than bytes we believe it produces.

The fake controller runs in a child process: the driver's blocking calls may hold the GIL,
and its UDP socket only waits 1 ms for each reply.

Run from the repository root: `python -m tests.vectors.capture [--out FILE]`.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import socket
import struct
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from importlib.metadata import version
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, Literal

import trossen_arm as ta

from tests.vectors.dump_description import (
    CHARACTERISTIC_FIELDS,
    DEFAULT_JOINT_LIMITS,
    LIMIT_FIELDS,
    end_effector_dict,
    end_effector_floats,
    joint_characteristic_dict,
    joint_dict,
    joint_floats,
    joint_limit_dict,
    link_dict,
    link_floats,
    motor_parameter_floats,
    motor_parameters_list,
)

HOST = "127.0.0.1"
TCP_PORT = 50001
UDP_PORT = 50000
FIRMWARE = (1, 11, 1)
MODEL = 0  # wxai_v0
NUM_JOINTS = 7
DEFAULT_OUT = Path(__file__).resolve().parent / f"driver-{version('trossen_arm')}.json"
UDP_SAMPLES_PER_LABEL = 8  # first, last and evenly spaced distinct datagrams in between

COMMAND_NAMES = {
    0: "handshake",
    1: "set_home",
    2: "set_configuration",
    3: "get_configuration",
    4: "get_log",
    5: "update_default_eeprom",
    6: "reboot",
}
ADDRESS_NAMES = {
    0: "factory_reset_flag",
    1: "ip_method",
    2: "manual_ip",
    3: "dns",
    4: "gateway",
    5: "subnet",
    6: "joint_characteristics",
    7: "error_state",
    8: "modes",
    9: "end_effector",
    10: "joint_limits",
    11: "motor_parameters",
    12: "links",
    13: "joints",
}
ADDRESS = {name: addr for addr, name in ADDRESS_NAMES.items()}
LOG_TEXT = "capture server: joint 2 exceeded its position limit\n"

Channel = Literal["tcp", "udp"]
Direction = Literal["to_controller", "to_driver"]


def f32(values: Sequence[float]) -> bytes:
    return struct.pack(f"<{len(values)}f", *values)


def ipv4(text: str) -> bytes:
    """Network byte order, as the driver sends it (see README)."""
    return socket.inet_aton(text)


def default_joint_characteristics() -> list[dict[str, float]]:
    """Neutral characteristics: what a freshly flashed controller plausibly holds."""
    neutral = dict.fromkeys(CHARACTERISTIC_FIELDS, 0.0)
    neutral |= {"effort_correction": 1.0, "friction_transition_velocity": 0.01}
    return [dict(neutral) for _ in range(NUM_JOINTS)]


def default_configuration() -> dict[int, bytes]:
    """Initial value of every configuration address, encoded as on the wire."""
    ee = end_effector_dict(ta.StandardEndEffector.wxai_v0_follower)
    links = [link_dict(k) for k in ta.StandardLinks.wxai_v0_20260626]
    joints = [joint_dict(j) for j in ta.StandardJoints.wxai_v0_20260626]
    motor = motor_parameters_list(ta.StandardMotorParameters.wxai_v0_default)
    chars = default_joint_characteristics()
    return {
        0: b"\x00",
        1: b"\x00",  # manual
        2: ipv4("192.168.1.2"),
        3: ipv4("8.8.8.8"),
        4: ipv4("192.168.1.1"),
        5: ipv4("255.255.255.0"),
        6: f32([jc[name] for jc in chars for name in CHARACTERISTIC_FIELDS]),
        7: b"\x00",
        8: bytes(NUM_JOINTS),
        9: f32(end_effector_floats(ee)),
        10: f32([v for row in DEFAULT_JOINT_LIMITS for v in row]),
        11: f32(motor_parameter_floats(motor)),
        12: f32([v for k in links for v in link_floats(k)]),
        13: f32([v for j in joints for v in joint_floats(j)]),
    }


# --------------------------------------------------------------------------- controller


@dataclass
class Record:
    label: str
    channel: Channel
    direction: Direction
    data: bytes
    message: str
    seq: int = 0  # index among this label's distinct UDP inputs (pairs input and output)
    peer_port: int = 0  # the driver's UDP source port, to compare with the handshake


@dataclass
class JointState:
    position: float = 0.0
    velocity: float = 0.0
    effort: float = 0.0
    external_effort: float = 0.0
    rotor_temperature: float = 35.0
    driver_temperature: float = 40.0


@dataclass
class FakeController:
    """Answers like a controller; every method runs on a server thread."""

    config: dict[int, bytes] = field(default_factory=default_configuration)
    label: str = "startup"
    error_state: int = 0
    records: list[Record] = field(default_factory=list)
    joints: list[JointState] = field(
        default_factory=lambda: [JointState() for _ in range(NUM_JOINTS)]
    )
    lock: threading.Lock = field(default_factory=threading.Lock)
    overrides: dict[int, bytes] = field(default_factory=dict)  # one-shot replies by command
    _last_udp: bytes = b""
    _udp_seq: dict[str, int] = field(default_factory=dict)
    _output_id: int = 0
    _last_time: float = field(default_factory=time.monotonic)
    _t0: float = field(default_factory=time.monotonic)

    def record(self, channel: Channel, direction: Direction, data: bytes, message: str) -> None:
        with self.lock:
            self.records.append(Record(self.label, channel, direction, data, message))

    # TCP ---------------------------------------------------------------

    def tcp_reply(self, payload: bytes) -> bytes:
        command = payload[0]
        if command in self.overrides:  # fault injection, for experiments
            return self.overrides.pop(command)
        err = bytes([self.error_state])
        if command == 0:
            return err + bytes([MODEL, *FIRMWARE])
        if command == 2:
            address, value = payload[1], payload[2:]
            self.config[address] = value
            if address == ADDRESS["error_state"]:
                self.error_state = value[0]
            return bytes([self.error_state])
        if command == 3:
            address = payload[1]
            if address == ADDRESS["error_state"]:
                return err + err
            if address not in self.config:
                return bytes([13])  # invalid_configuration_address
            return err + self.config[address]
        if command == 4:  # the log is the whole reply: no error-state byte (see README)
            return LOG_TEXT.encode() + b"\x00"
        return err

    @staticmethod
    def tcp_message(payload: bytes) -> str:
        name = COMMAND_NAMES.get(payload[0], f"command_{payload[0]}")
        if payload[0] in (2, 3) and len(payload) > 1:
            name += ":" + ADDRESS_NAMES.get(payload[1], f"address_{payload[1]}")
        return name

    # UDP ---------------------------------------------------------------

    def udp_reply(self, datagram: bytes) -> bytes:
        now = time.monotonic()
        dt, self._last_time = now - self._last_time, now
        if datagram[:1] == b"\x00" and len(datagram) >= 1 + 16 * NUM_JOINTS:
            for i, joint in enumerate(self.joints):
                mode, a, b, _ = struct.unpack_from("<B3x3f", datagram, 1 + 16 * i)
                self._follow(joint, mode, a, b, min(dt, 0.01))
        self._output_id += 1
        stamp = int((now - self._t0) * 1e6)
        out = struct.pack("<BI4xQ", self.error_state, self._output_id, stamp)
        for j in self.joints:
            out += struct.pack(
                "<6f",
                j.position,
                j.velocity,
                j.effort,
                j.external_effort,
                j.rotor_temperature,
                j.driver_temperature,
            )
        return out

    @staticmethod
    def _follow(joint: JointState, mode: int, a: float, b: float, dt: float) -> None:
        """Make the feedback track the command so the driver's trajectories proceed."""
        if mode == 1:
            joint.position, joint.velocity = a, b
        elif mode == 2:
            joint.velocity = a
            joint.position += a * dt
        elif mode == 3:
            joint.external_effort = a
        elif mode == 4:
            joint.effort = a
        else:
            joint.velocity = 0.0

    def on_udp(self, datagram: bytes, reply: bytes, peer_port: int) -> None:
        """Keep each datagram that differs from the previous one, and our answer to it
        (also when only our answer's error state changed)."""
        key = bytes(reply[:1]) + datagram
        if key == self._last_udp:
            return
        self._last_udp = key
        with self.lock:
            seq = self._udp_seq.get(self.label, 0)
            self._udp_seq[self.label] = seq + 1
            message = "robot_input" if datagram[:1] == b"\x00" else "request_output"
            self.records += [
                Record(self.label, "udp", "to_controller", datagram, message, seq, peer_port),
                Record(self.label, "udp", "to_driver", reply, "robot_output", seq, peer_port),
            ]


def _recv_exact(conn: socket.socket, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = conn.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("peer closed")
        buf += chunk
    return buf


def _serve_tcp_client(ctl: FakeController, conn: socket.socket) -> None:
    with conn:
        try:
            while True:
                (length,) = struct.unpack("<H", _recv_exact(conn, 2))
                payload = _recv_exact(conn, length)
                message = ctl.tcp_message(payload)
                ctl.record("tcp", "to_controller", payload, message)
                reply = ctl.tcp_reply(payload)
                ctl.record("tcp", "to_driver", reply, message + ":reply")
                conn.sendall(struct.pack("<H", len(reply)) + reply)
        except (ConnectionError, OSError):
            return


def _serve_tcp(ctl: FakeController, sock: socket.socket) -> None:
    while True:
        conn, _ = sock.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        threading.Thread(target=_serve_tcp_client, args=(ctl, conn), daemon=True).start()


def _serve_udp(ctl: FakeController, sock: socket.socket) -> None:
    while True:
        datagram, peer = sock.recvfrom(2048)
        reply = ctl.udp_reply(datagram)
        sock.sendto(reply, peer)
        ctl.on_udp(datagram, reply, peer[1])


def serve(control: Connection) -> None:
    """Child-process entry point: serve until told to stop over `control`.

    Control messages: ("label", str), ("error_state", int), ("override", command, reply),
    ("records",), ("stop",).
    """
    ctl = FakeController()
    tcp = socket.create_server((HOST, TCP_PORT))
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind((HOST, UDP_PORT))
    threading.Thread(target=_serve_tcp, args=(ctl, tcp), daemon=True).start()
    threading.Thread(target=_serve_udp, args=(ctl, udp), daemon=True).start()
    control.send("ready")
    while True:
        kind, *args = control.recv()
        if kind == "label":
            with ctl.lock:
                ctl.label = args[0]
        elif kind == "error_state":
            ctl.error_state = args[0]
        elif kind == "override":
            ctl.overrides[args[0]] = args[1]
        elif kind == "records":
            with ctl.lock:
                control.send(list(ctl.records))
            continue
        elif kind == "stop":
            control.send("ok")
            return
        control.send("ok")


# --------------------------------------------------------------------------- scenario


class Session:
    """Driver-side handle on the fake controller: labels steps and notes what was commanded."""

    def __init__(self) -> None:
        ctx = mp.get_context("spawn")
        self.control, child = ctx.Pipe()
        self.process = ctx.Process(target=serve, args=(child,), daemon=True)
        self.process.start()
        if self.control.recv() != "ready":
            raise RuntimeError("capture server failed to start")
        self.commanded: dict[str, dict[str, Any]] = {}

    def _call(self, *msg: Any) -> Any:
        self.control.send(msg)
        return self.control.recv()

    def step(self, label: str, **commanded: Any) -> dict[str, Any]:
        """Start a step; later traffic is attributed to it. Returns its (mutable) commanded."""
        if label in self.commanded:
            raise ValueError(f"duplicate label {label}")
        self._call("label", label)
        self.commanded[label] = commanded
        return commanded

    def set_error_state(self, value: int) -> None:
        self._call("error_state", value)

    def override(self, command: int, reply: bytes) -> None:
        """Answer the next TCP request with this command byte with `reply` instead."""
        self._call("override", command, reply)

    def records(self) -> list[dict[str, Any]]:
        return select_records(self._call("records"), self.commanded)

    def close(self) -> None:
        self._call("stop")
        self.process.join(5)


def select_records(
    records: Sequence[Record], commanded: dict[str, dict[str, Any]]
) -> list[dict[str, Any]]:
    """Keep all TCP traffic, and a few UDP input/output pairs per label: the first, the last
    and evenly spaced ones in between (mid-trajectory)."""
    counts: dict[str, int] = {}
    for r in records:
        if r.channel == "udp":
            counts[r.label] = max(counts.get(r.label, 0), r.seq + 1)
    out = []
    for r in records:
        row: dict[str, Any] = {
            "label": r.label,
            "channel": r.channel,
            "direction": r.direction,
            "message": r.message,
            "hex": r.data.hex(),
        }
        if r.channel == "udp":
            n = counts[r.label]
            k = UDP_SAMPLES_PER_LABEL - 1
            keep = {round(i * (n - 1) / k) for i in range(k + 1)}
            if r.seq not in keep:
                continue
            row |= {"seq": r.seq, "count": n, "peer_port": r.peer_port}
        row["commanded"] = commanded.get(r.label, {})
        out.append(row)
    return out


def attempt(call: Callable[[], object]) -> str | None:
    """Run a driver call expected to raise; return what it raised."""
    try:
        call()
    except Exception as exc:  # the driver raises its own RuntimeError subclass
        return f"{type(exc).__name__}: {exc}"
    return None


def run_scenario(session: Session) -> None:
    """Drive the real driver through every configuration read and write and every mode."""
    # Note: TrossenArmDriver.set_logger_backend(<python callable>) makes 1.11.0 segfault at
    # interpreter exit, so the driver logs to the console instead.
    follower = ta.StandardEndEffector.wxai_v0_follower
    driver = ta.TrossenArmDriver()

    session.step(
        "configure",
        model=0,
        end_effector=end_effector_dict(follower),
        clear_error=False,
        client_ip=HOST,
        modes=[0] * NUM_JOINTS,
        firmware=list(FIRMWARE),
    )
    driver.configure(ta.Model.wxai_v0, follower, HOST, False, 5.0)

    # Every getter reads its address from the controller. "driver_value" is what the driver
    # decoded from the reply, so a codec can be checked against the vendor's own decoding.
    getters: list[tuple[str, int, Callable[[], Any]]] = [
        ("joint_limits", 10, lambda: [joint_limit_dict(x) for x in driver.get_joint_limits()]),
        ("motor_parameters", 11, lambda: motor_parameters_list(driver.get_motor_parameters())),
        ("links", 12, lambda: [link_dict(x) for x in driver.get_links()]),
        ("joints", 13, lambda: [joint_dict(x) for x in driver.get_joints()]),
        ("end_effector", 9, lambda: end_effector_dict(driver.get_end_effector())),
        (
            "joint_characteristics",
            6,
            lambda: [joint_characteristic_dict(x) for x in driver.get_joint_characteristics()],
        ),
        ("modes", 8, lambda: [int(m) for m in driver.get_modes()]),
        ("ip_method", 1, lambda: int(driver.get_ip_method())),
        ("manual_ip", 2, driver.get_manual_ip),
        ("dns", 3, driver.get_dns),
        ("gateway", 4, driver.get_gateway),
        ("subnet", 5, driver.get_subnet),
        ("factory_reset_flag", 0, driver.get_factory_reset_flag),
        ("error_information", 7, driver.get_error_information),
    ]

    def read_all(suffix: str = "") -> None:
        for name, address, getter in getters:
            step = session.step(f"get_{name}{suffix}", address=address)
            step["driver_value"] = getter()

    read_all()

    # Every configuration write. Values differ from what the controller reported, and
    # fields within a record differ from each other, so field-order mistakes show.
    motor = ta.StandardMotorParameters.wxai_v0_20250509
    session.step("set_motor_parameters", address=11, value=motor_parameters_list(motor))
    driver.set_motor_parameters(motor)

    links = ta.StandardLinks.wxai_v0_20250509
    session.step("set_links", address=12, value=[link_dict(k) for k in links])
    driver.set_links(links)

    joints = ta.StandardJoints.wxai_v0_20250509
    session.step("set_joints", address=13, value=[joint_dict(j) for j in joints])
    driver.set_joints(joints)

    limits = []
    for i, row in enumerate(DEFAULT_JOINT_LIMITS):
        limit = ta.JointLimit()
        for name, v in zip(LIMIT_FIELDS, row, strict=True):
            setattr(limit, name, v)
        limit.velocity_tolerance = 0.5 + 0.1 * i
        limits.append(limit)
    session.step("set_joint_limits", address=10, value=[joint_limit_dict(x) for x in limits])
    driver.set_joint_limits(limits)

    chars = []
    for i in range(NUM_JOINTS):
        jc = ta.JointCharacteristic()
        jc.effort_correction = 1.1 + 0.01 * i
        jc.friction_transition_velocity = 0.02 + 0.001 * i
        jc.friction_constant_term = 0.3 + 0.01 * i
        jc.friction_coulomb_coef = 0.05 + 0.01 * i
        jc.friction_viscous_coef = 0.07 + 0.01 * i
        jc.position_offset = 0.001 * (i + 1)
        chars.append(jc)
    session.step(
        "set_joint_characteristics",
        address=6,
        value=[joint_characteristic_dict(x) for x in chars],
    )
    driver.set_joint_characteristics(chars)

    # A copy of the leader with a distinctive tool frame, to see whether it is ever sent.
    # (ArrayDouble6(list) segfaults in 1.11.0, so fill it element by element.)
    leader = ta.EndEffector()
    for name in (
        "palm",
        "finger_left",
        "finger_right",
        "offset_finger_left",
        "offset_finger_right",
        "pitch_circle_radius",
    ):
        setattr(leader, name, getattr(ta.StandardEndEffector.wxai_v0_leader, name))
    tool = ta.ArrayDouble6()
    for i, v in enumerate([0.11, 0.12, 0.13, 0.14, 0.15, 0.16]):
        tool[i] = v
    leader.t_flange_tool = tool
    session.step("set_end_effector", address=9, value=end_effector_dict(leader))
    driver.set_end_effector(leader)

    session.step("set_ip_method", address=1, value=1, name="dhcp")
    driver.set_ip_method(ta.IPMethod.dhcp)
    for name, text in [
        ("manual_ip", "10.20.30.40"),
        ("dns", "1.0.0.1"),
        ("gateway", "10.20.30.1"),
        ("subnet", "255.255.240.0"),
    ]:
        session.step(f"set_{name}", address=ADDRESS[name], value=text)
        getattr(driver, f"set_{name}")(text)
    session.step("set_factory_reset_flag", address=0, value=True)
    driver.set_factory_reset_flag(True)

    read_all("_after_set")  # the controller echoes what was set; the driver decodes it

    # Modes and motion. Goals stay inside the default joint limits.
    def modes(label: str, mode: ta.Mode) -> None:
        session.step(label, address=8, modes=[int(mode)] * NUM_JOINTS)
        driver.set_all_modes(mode)
        time.sleep(0.05)

    def motion(label: str, mode: ta.Mode, call: Callable[..., None], goals: list[float]) -> None:
        start = list(driver.get_all_positions())  # from the last UDP output, no TCP
        session.step(
            label,
            modes=[int(mode)] * NUM_JOINTS,
            goal_time=0.5,
            goals=goals,
            start_positions=start,
            quantity=mode.name,
        )
        call(goals, 0.5, True)
        time.sleep(0.05)

    p, v = ta.Mode.position, ta.Mode.velocity
    x, e = ta.Mode.external_effort, ta.Mode.effort
    modes("set_all_modes_idle", ta.Mode.idle)
    modes("set_all_modes_position", p)
    motion("set_all_positions", p, driver.set_all_positions, [0.3, 0.8, 0.9, -0.2, 0.25, 0.5, 0.02])
    modes("set_all_modes_velocity", v)
    motion(
        "set_all_velocities", v, driver.set_all_velocities, [0.1, -0.1, 0.05, 0.2, -0.2, 0.3, 0.01]
    )
    motion("set_all_velocities_to_zero", v, driver.set_all_velocities, [0.0] * NUM_JOINTS)
    modes("set_all_modes_external_effort", x)
    motion(
        "set_all_external_efforts",
        x,
        driver.set_all_external_efforts,
        [1.0, -2.0, 1.5, 0.3, -0.2, 0.1, 5.0],
    )
    modes("set_all_modes_effort", e)
    motion("set_all_efforts", e, driver.set_all_efforts, [0.5, 3.0, 2.0, -0.4, 0.2, -0.1, 4.0])
    modes("set_all_modes_idle_again", ta.Mode.idle)

    # An error in a UDP output makes the driver fetch the controller's log by itself.
    session.step("get_log", error_state=15, log=LOG_TEXT)
    session.set_error_state(15)
    time.sleep(0.2)
    c = session.step("command_while_error", call="set_all_modes(position)")
    c["raised"] = attempt(lambda: driver.set_all_modes(ta.Mode.position))
    c = session.step("get_error_information_while_error")
    c["raised"] = attempt(lambda: c.update(driver_value=driver.get_error_information()))

    # clear_error() = cleanup() + configure(clear_error=True), which writes error_state 0.
    session.step(
        "clear_error",
        address=7,
        value=0,
        modes=[0] * NUM_JOINTS,
        end_effector=end_effector_dict(follower),
    )
    driver.clear_error()

    session.step("cleanup_reboot", reboot_controller=True, modes=[0] * NUM_JOINTS)
    driver.cleanup(reboot_controller=True)
    time.sleep(0.05)
    session.step("end")


def to_json(doc: dict[str, Any]) -> str:
    """One record per line: small diffs when the vectors are regenerated."""
    meta = {k: v for k, v in doc.items() if k not in ("steps", "records")}
    head = json.dumps(meta, indent=1)[:-2]
    steps = ",\n".join(f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in doc["steps"].items())
    rows = ",\n".join(f"  {json.dumps(r)}" for r in doc["records"])
    return f'{head},\n "steps": {{\n{steps}\n }},\n "records": [\n{rows}\n ]\n}}\n'


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    session = Session()
    failed = False
    try:
        run_scenario(session)
    except Exception:
        traceback.print_exc()
        failed = True
    records = session.records()
    session.close()
    if failed:  # keep what was captured for diagnosis, but never as the golden file
        args.out = args.out.with_suffix(".failed.json")
    doc = {
        "driver": f"trossen_arm {version('trossen_arm')}",
        "captured": datetime.now(timezone.utc).date().isoformat(),
        "generator": "python -m tests.vectors.capture",
        "steps": session.commanded,
        "records": records,
    }
    args.out.write_text(to_json(doc))
    print(f"wrote {len(records)} records to {args.out}")
    if failed:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
