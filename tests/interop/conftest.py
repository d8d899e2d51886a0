"""Shared fixtures of the interop suite: the emulator as a real daemon, the vendor driver.

Each emulator instance runs as its own `python -m emulator` process on its own loopback
address (127.0.0.21, .22, …), because the driver cannot choose ports: TCP 50001 and UDP 50000
are fixed, so two controllers can only coexist on different addresses. An address whose ports
are still held (say by a daemon left over from an aborted run) is skipped.

Readiness is the daemon's JSON log line with `"event": "start"` on stderr — never a probe
connection, because the controller accepts one TCP client at a time and a probe would count.
Teardown sends SIGINT and requires exit code 0 within one second (an acceptance point).

`trossen_arm` is imported lazily here; each test module calls `pytest.importorskip`.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import msgpack
import pytest

REPO = Path(__file__).resolve().parents[2]
TCP_PORT = 50001
UDP_PORT = 50000
START_TIMEOUT_S = 20.0
"""Importing MuJoCo and building the model takes a second or two on a cold cache."""
STOP_TIMEOUT_S = 1.0
"""Acceptance: SIGINT/SIGTERM stop the daemon cleanly within one second."""
CONFIGURE_TIMEOUT_S = 5.0

T = TypeVar("T")

_addresses = itertools.count(21)


def _ports_free(ip: str) -> bool:
    """Can (ip, 50001/tcp) and (ip, 50000/udp) be bound? Binding is not a client connection."""
    tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        # Like asyncio's start_server: TIME_WAIT leftovers do not block, a listener does.
        tcp.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        tcp.bind((ip, TCP_PORT))
        udp.bind((ip, UDP_PORT))
    except OSError:
        return False
    finally:
        tcp.close()
        udp.close()
    return True


def next_address() -> str:
    """A fresh loopback address per emulator instance whose controller ports are free."""
    for n in _addresses:
        if n > 250:
            break
        ip = f"127.0.0.{n}"
        if _ports_free(ip):
            return ip
    raise RuntimeError("no free loopback address in 127.0.0.21–250 for an emulator")


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(
    condition: Callable[[], T], timeout: float, what: str, interval: float = 0.005
) -> T:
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


def launch(*args: str, ip: str | None = None) -> Emulator:
    """Start `python -m emulator` on a fresh loopback address and wait for its start line."""
    ip = ip or next_address()
    lab_port = free_tcp_port()
    command = [
        sys.executable,
        "-m",
        "emulator",
        "--arm-ip",
        ip,
        "--lab-port",
        str(lab_port),
        *args,
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    process = subprocess.Popen(
        command,
        cwd=REPO,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=env,
    )
    emu = Emulator(ip, lab_port, tuple(args), process)
    emu.start_reader()
    try:
        emu.wait_event("start", START_TIMEOUT_S)
    except BaseException:
        with contextlib.suppress(Exception):
            process.kill()
            process.wait(5.0)
        raise
    return emu


def shutdown(emu: Emulator) -> None:
    """The fixture's teardown: SIGINT, exit code 0 within one second."""
    if emu.stopped is not None:
        return  # the test stopped it and checked the exit itself
    code, elapsed = emu.stop(signal.SIGINT)
    assert code == 0, f"emulator {emu.ip} exited with {code} after SIGINT:\n{emu.log_text()}"
    assert elapsed < STOP_TIMEOUT_S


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
    """A default emulator: wxai plant, 0.2 kg payload, firmware 1.11.1, realtime clock."""
    return start_emulator()


@pytest.fixture
def connect(start_emulator: Callable[..., Emulator]) -> Iterator[Callable[..., Any]]:
    """Factory: `connect(emu)` → a configured vendor `TrossenArmDriver` (cleaned up after).

    It depends on `start_emulator`, so drivers are cleaned up before daemons are stopped.
    """
    import trossen_arm as ta

    drivers: list[Any] = []

    def make(emu: Emulator, clear_error: bool = False) -> Any:
        driver = ta.TrossenArmDriver()
        drivers.append(driver)
        driver.configure(
            ta.Model.wxai_v0,
            ta.StandardEndEffector.wxai_v0_follower,
            emu.ip,
            clear_error,
            CONFIGURE_TIMEOUT_S,
        )
        return driver

    yield make
    for driver in drivers:
        # Tests call cleanup() themselves; this is the safety net after a failure.
        with contextlib.suppress(RuntimeError):
            driver.cleanup()
