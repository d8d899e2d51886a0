"""The interop suite's harness: the emulator as a real daemon, the vendor driver beside it.

Each emulator instance runs as its own `python -m emulator` process on its own loopback
address (127.0.0.21, .22, …), because the driver cannot choose ports: TCP 50001 and UDP 50000
are fixed, so two controllers can only coexist on different addresses. An address whose ports
are still held (say by a daemon left over from an aborted run) is skipped.

Readiness is the daemon's JSON log line with `"event": "start"` on stderr — never a probe
connection, because the controller accepts one TCP client at a time and a probe would count.
Teardown sends SIGINT and requires exit code 0 within one second (an acceptance point).

`trossen_arm` is imported lazily here; each test module calls `pytest.importorskip`. The
fixtures that use all this live in conftest.py.
"""

from __future__ import annotations

import contextlib
import ctypes
import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import msgpack

from protocol.ports import controller_ports_free, free_port
from protocol.wire import TCP_PORT

REPO = Path(__file__).resolve().parents[2]


def older_driver_python(line: str) -> Path:
    """The interpreter of the older vendor driver `line` ("1.9", "1.10"), whose environment is
    named for the one running the tests: `.venv-driver-1.10` beside `.venv`,
    `.venv-py3.12-driver-1.10` beside `.venv-py3.12` (the Makefile builds them)."""
    venv = Path(sys.prefix).name if sys.prefix != sys.base_prefix else ".venv"
    return REPO / f"{venv}-driver-{line}" / "bin" / "python"


START_TIMEOUT_S = 20.0
"""Importing MuJoCo and building the model takes a second or two on a cold cache."""
STOP_TIMEOUT_S = 1.0
"""Acceptance: SIGINT/SIGTERM stop the daemon cleanly within one second."""
CONFIGURE_TIMEOUT_S = 5.0

T = TypeVar("T")

_addresses = itertools.count(21)


def next_address() -> str:
    """A fresh loopback address per emulator instance whose controller ports are free."""
    for n in _addresses:
        if n > 250:
            break
        ip = f"127.0.0.{n}"
        if controller_ports_free(ip):
            return ip
    raise RuntimeError("no free loopback address in 127.0.0.21–250 for an emulator")


def wait_until(condition: Callable[[], T], timeout: float, what: str, interval: float = 0.005) -> T:
    """Poll `condition` until it returns something truthy; fail after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


@dataclass
class Emulator:
    """One running daemon: its address, its lab port, its parsed stderr log."""

    ip: str
    lab_port: int
    args: tuple[str, ...]
    process: subprocess.Popen[bytes]
    lines: list[dict[str, Any]] = field(default_factory=list)
    raw: list[str] = field(default_factory=list)
    stopped: tuple[int, float] | None = None
    """(exit code, seconds) once `stop` has run."""
    _changed: threading.Condition = field(default_factory=threading.Condition)
    _reader: threading.Thread | None = None

    def start_reader(self) -> None:
        self._reader = threading.Thread(target=self._read_stderr, daemon=True)
        self._reader.start()

    def _read_stderr(self) -> None:
        assert self.process.stderr is not None
        for line in iter(self.process.stderr.readline, b""):
            text = line.decode("utf-8", "replace").rstrip("\n")
            try:
                entry = json.loads(text)
            except ValueError:
                entry = None
            with self._changed:
                self.raw.append(text)
                if isinstance(entry, dict):
                    self.lines.append(entry)
                self._changed.notify_all()
        with self._changed:
            self._changed.notify_all()

    def log_text(self) -> str:
        with self._changed:
            return "\n".join(self.raw)

    def events(self, event: str) -> list[dict[str, Any]]:
        with self._changed:
            return [e for e in self.lines if e.get("event") == event]

    def wait_event(self, event: str, timeout: float) -> dict[str, Any]:
        """The first log line with this event; fails if the process dies or time runs out."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while True:
                for entry in self.lines:
                    if entry.get("event") == event:
                        return entry
                if self.process.poll() is not None and not (
                    self._reader and self._reader.is_alive()
                ):
                    raise AssertionError(
                        f"emulator {self.ip} exited with {self.process.returncode} before "
                        f"logging {event!r}:\n{chr(10).join(self.raw)}"
                    )
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(
                        f"emulator {self.ip} did not log {event!r} within {timeout:g} s:\n"
                        + "\n".join(self.raw)
                    )
                self._changed.wait(min(remaining, 0.1))

    # --- the lab control plane -----------------------------------------------------------

    def lab(self, op: str, **fields: Any) -> dict[str, Any]:
        """One msgpack request/reply on the lab port (a fresh connection per request)."""
        with socket.create_connection(("127.0.0.1", self.lab_port), timeout=5.0) as s:
            s.sendall(msgpack.packb({"op": op, **fields}, use_bin_type=True))
            unpacker = msgpack.Unpacker(raw=False, strict_map_key=False)
            while True:
                chunk = s.recv(65536)
                if not chunk:
                    raise AssertionError(f"lab closed the connection before answering {op}")
                unpacker.feed(chunk)
                for reply in unpacker:
                    return reply  # type: ignore[no-any-return]

    def status(self) -> dict[str, Any]:
        """The lab's view of this emulator's (only) arm."""
        reply = self.lab("status")
        assert reply["ok"], reply
        return reply["arms"][0]  # type: ignore[no-any-return]

    def counters(self) -> dict[str, int]:
        return self.status()["counters"]  # type: ignore[no-any-return]

    # --- lifecycle ----------------------------------------------------------------------

    @property
    def alive(self) -> bool:
        return self.process.poll() is None

    def stop(self, sig: int = signal.SIGINT, timeout: float = STOP_TIMEOUT_S) -> tuple[int, float]:
        """Signal the daemon; return (exit code, seconds it took). Kills it if it hangs."""
        if self.stopped is not None:
            return self.stopped
        if not self.alive:
            raise AssertionError(
                f"emulator {self.ip} died with {self.process.returncode}:\n{self.log_text()}"
            )
        t0 = time.monotonic()
        self.process.send_signal(sig)
        try:
            code = self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(5.0)
            raise AssertionError(
                f"emulator {self.ip} ignored {signal.Signals(sig).name} for {timeout:g} s"
            ) from None
        elapsed = time.monotonic() - t0
        if self._reader is not None:
            self._reader.join(2.0)
        self.stopped = (code, elapsed)
        return self.stopped


_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform == "linux" else None
PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """Child side of fork: SIGTERM the daemon if the test process dies (no orphans)."""
    if _LIBC is not None:
        _LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _spawn(ip: str, args: tuple[str, ...]) -> Emulator:
    lab_port = free_port()
    command = [sys.executable, "-m", "emulator", "--arm-ip", ip, "--lab-port", str(lab_port)]
    process = subprocess.Popen(
        [*command, *args],
        cwd=REPO,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        preexec_fn=_die_with_parent if _LIBC is not None else None,
    )
    emu = Emulator(ip, lab_port, args, process)
    emu.start_reader()
    return emu


def launch(*args: str, attempts: int = 3) -> Emulator:
    """Start `python -m emulator` on a fresh loopback address and wait for its start line.

    If another run took the address (or the lab port) between our probe and the daemon's
    bind, the daemon exits 2 after logging a "bind" event: try the next address.
    """
    for attempt in range(attempts):
        emu = _spawn(next_address(), args)
        try:
            emu.wait_event("start", START_TIMEOUT_S)
            return emu
        except AssertionError:
            if emu.process.poll() == 2 and emu.events("bind") and attempt < attempts - 1:
                continue
            raise
        finally:
            if emu.process.poll() is None and not emu.events("start"):
                emu.process.kill()
                emu.process.wait(5.0)
    raise AssertionError("unreachable")  # pragma: no cover


def shutdown(emu: Emulator) -> None:
    """The fixture's teardown: SIGINT, exit code 0 within one second."""
    if emu.stopped is not None:
        return  # the test stopped it and checked the exit itself
    code, elapsed = emu.stop(signal.SIGINT)
    assert code == 0, f"emulator {emu.ip} exited with {code} after SIGINT:\n{emu.log_text()}"
    assert elapsed < STOP_TIMEOUT_S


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


class RawClient:
    """A hand-rolled configuration-channel client (protocol.wire codecs), for what the vendor
    driver would never send. Remember: the controller takes one TCP client at a time."""

    def __init__(self, ip: str, timeout: float = 2.0) -> None:
        from protocol.wire import FrameDecoder

        self.ip = ip
        self.sock = socket.create_connection((ip, TCP_PORT), timeout=timeout)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.decoder = FrameDecoder(max_frame=0xFFFF)
        self._pending: list[bytes] = []

    def send_payload(self, payload: bytes) -> None:
        from protocol.wire import frame

        self.sock.sendall(frame(payload))

    def recv_payload(self) -> bytes | None:
        """The next reply payload, or None once the controller has closed the connection."""
        while not self._pending:
            try:
                chunk = self.sock.recv(65536)
            except ConnectionResetError:
                return None
            if not chunk:
                return None
            self._pending += list(self.decoder.feed(chunk))
        return self._pending.pop(0)

    def request(self, request: Any) -> Any:
        from protocol.wire import decode_tcp_reply, encode_tcp_request

        self.send_payload(encode_tcp_request(request))
        payload = self.recv_payload()
        assert payload is not None, f"the controller closed the connection on {request}"
        return decode_tcp_reply(request, payload)

    def handshake(self, udp: socket.socket) -> Any:
        """Name `udp` (bound on 127.0.0.1) as the real-time endpoint."""
        from ipaddress import IPv4Address

        from protocol.wire import HandshakeRequest

        host, port = udp.getsockname()[:2]
        return self.request(HandshakeRequest(IPv4Address(host), port))

    def closed_by_peer(self, timeout: float = 2.0) -> bool:
        """Does the controller close this connection (EOF or reset) within `timeout`?"""
        self.sock.settimeout(timeout)
        try:
            return self.sock.recv(65536) == b""
        except ConnectionResetError:
            return True
        except TimeoutError:
            return False

    def close(self) -> None:
        """Half-close and wait for the controller's EOF: once it has closed its side it has
        also let this client go, so the next connection is not refused as a second client."""
        with contextlib.suppress(OSError):
            self.sock.shutdown(socket.SHUT_WR)
            self.closed_by_peer()
        self.sock.close()

    def __enter__(self) -> RawClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
