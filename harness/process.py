"""The emulator as a process, for the tests, the benchmarks, the soak and the scripts alike.

Each emulator runs as its own `python -m emulator` on its own loopback address
(`hostio.ports.free_loopback`), because the driver cannot choose ports: TCP 50001 and UDP
50000 are fixed, so two controllers can only coexist on different addresses.

Readiness is the daemon's JSON log line with `"event": "start"` on stderr — never a probe
connection, because the controller accepts one TCP client at a time and a probe would count.
Teardown sends SIGINT and requires exit code 0 within one second. Every lab call has a
deadline: a daemon that misses it is reported (`LabTimeout`), never waited for.
"""

from __future__ import annotations

import asyncio
import ctypes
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

from hostio.ports import free_loopback, free_port
from protocol.lab import LabStream, pack

REPO = Path(__file__).resolve().parents[1]

START_TIMEOUT_S = 20.0
"""Importing MuJoCo and building the model takes a second or two on a cold cache."""
STOP_TIMEOUT_S = 1.0
"""Acceptance: SIGINT/SIGTERM stop the daemon cleanly within one second."""
T = TypeVar("T")


def _poll(
    condition: Callable[[], T | None], deadline: float, timeout: float, what: str
) -> T | None:
    """One poll of `wait_until`'s: the condition's value if truthy, None to poll again, and
    AssertionError once `deadline` has passed."""
    value = condition()
    if value:
        return value
    if time.monotonic() > deadline:
        raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
    return None


def wait_until(
    condition: Callable[[], T | None], timeout: float, what: str, interval: float = 0.005
) -> T:
    """Poll `condition` until it returns something truthy; fail after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while (value := _poll(condition, deadline, timeout, what)) is None:
        time.sleep(interval)
    return value


async def wait_until_async(
    condition: Callable[[], T | None], timeout: float, what: str, interval: float = 0.005
) -> T:
    """`wait_until` for a coroutine: the event loop runs between polls (another task, or
    another process, makes the condition true; no event tells this one when)."""
    deadline = time.monotonic() + timeout
    while (value := _poll(condition, deadline, timeout, what)) is None:
        await asyncio.sleep(interval)
    return value


class LabTimeout(RuntimeError):
    """The lab did not answer in time: the daemon hangs (or is gone)."""


def lab_call(
    port: int,
    op: str,
    timeout_s: float = 2.0,
    token: str | None = None,
    host: str = "127.0.0.1",
    **fields: Any,
) -> dict[str, Any]:
    """One lab request on a fresh connection; raises `LabTimeout` after `timeout_s`."""
    message = {"op": op, **fields}
    if token is not None:
        message["token"] = token
    deadline = time.monotonic() + timeout_s
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as s:
            s.sendall(pack(message))
            stream = LabStream()
            while True:
                s.settimeout(max(0.01, deadline - time.monotonic()))
                chunk = s.recv(65536)
                if not chunk:
                    raise LabTimeout(f"lab {host}:{port} closed the connection before answering")
                for reply in stream.feed(chunk):
                    return dict(reply)
    except (TimeoutError, OSError) as exc:
        raise LabTimeout(f"lab {host}:{port}: no answer to {op} in {timeout_s:g}s: {exc}") from None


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
        """One lab request and its reply (a fresh connection per request)."""
        return lab_call(self.lab_port, op, 5.0, **fields)

    def status(self) -> dict[str, Any]:
        """The lab's view of this emulator's (only) arm."""
        reply = self.lab("status")
        assert reply["ok"], reply
        return reply["arms"][0]

    def counters(self) -> dict[str, int]:
        return self.status()["counters"]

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
        emu = _spawn(free_loopback(), args)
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


def status(emu: Emulator, timeout_s: float = 2.0, **fields: Any) -> dict[str, Any]:
    """The whole lab status (daemon timing and every arm); raises `LabTimeout`."""
    reply = lab_call(emu.lab_port, "status", timeout_s, **fields)
    if not reply.get("ok"):
        raise RuntimeError(f"lab status failed: {reply}")
    return reply


def kill(emu: Emulator, sig: int = signal.SIGKILL) -> None:
    """Kill the daemon (no cleanup: the kernel closes its sockets)."""
    if emu.alive:
        emu.process.send_signal(sig)
        emu.process.wait(5.0)
    emu.stopped = (emu.process.returncode, 0.0)


def respawn(emu: Emulator) -> Emulator:
    """A new daemon on the same address with the same flags (a new lab port), not yet up.

    Call it from a thread that outlives the daemon (not `asyncio.to_thread`): the daemon's
    parent-death signal fires when the thread that spawned it exits.
    """
    return _spawn(emu.ip, emu.args)


def started(new: Emulator) -> Emulator:
    """`new` once it serves (any thread may wait); killed if it never does."""
    try:
        new.wait_event("start", START_TIMEOUT_S)
    except AssertionError:
        if new.alive:
            new.process.kill()
            new.process.wait(5.0)
        raise
    return new
