"""The configuration and lab ports' bounds, at their real values (the tests patch them).

* A stalled frame (`SLOW_FRAME_S`, 10 s): how long the daemon keeps a connection whose frame
  stopped coming, and whether a legitimate driver can connect meanwhile (one TCP slot).
* A trickled frame (one byte every few seconds): whether the bound holds at all.
* Oversized length prefixes, the largest legal frame; a lab message over 1 MiB.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time
from typing import Any

from client.driver import ArmDriver
from protocol.lab import pack
from protocol.wire import MAX_FRAME, frame

from .daemon import Emulator, status

TCP_PORT = 50001


def _closed(sock: socket.socket, timeout_s: float) -> bool:
    sock.settimeout(timeout_s)
    try:
        return sock.recv(65536) == b""
    except (ConnectionResetError, BrokenPipeError):
        return True
    except TimeoutError:
        return False


async def _try_driver(ip: str) -> str:
    driver = ArmDriver(ip, timeout_s=2.0)
    try:
        await driver.connect()
        return "connected"
    except Exception as exc:
        return f"refused: {type(exc).__name__}: {exc}"
    finally:
        await driver.close()


def stalled_frame(emu: Emulator, limit_s: float = 20.0) -> dict[str, Any]:
    """One byte of a 64-byte frame, then nothing."""
    sock = socket.create_connection((emu.ip, TCP_PORT), timeout=2.0)
    sock.sendall(b"\x40\x00\x02")
    t0 = time.monotonic()
    time.sleep(1.0)
    during = asyncio.run(_try_driver(emu.ip))
    closed = _closed(sock, limit_s - 1.0)
    elapsed = time.monotonic() - t0
    sock.close()
    time.sleep(0.1)
    after = asyncio.run(_try_driver(emu.ip))
    return {
        "closed": closed,
        "closed_after_s": elapsed if closed else None,
        "legit_driver_during": during,
        "legit_driver_after": after,
        "log": [e["msg"] for e in emu.events("tcp_slow")],
    }


def trickled_frame(emu: Emulator, every_s: float = 4.0, hold_s: float = 24.0) -> dict[str, Any]:
    """A 200-byte frame sent one byte every `every_s` (bounded by `hold_s`)."""
    sock = socket.create_connection((emu.ip, TCP_PORT), timeout=2.0)
    sock.sendall(b"\xc8\x00")
    t0 = time.monotonic()
    closed = False
    sent = 0
    while time.monotonic() - t0 < hold_s:
        try:
            sock.sendall(b"\x00")
            sent += 1
        except OSError:
            closed = True
            break
        if _closed(sock, every_s):
            closed = True
            break
    held = time.monotonic() - t0
    during = asyncio.run(_try_driver(emu.ip))
    sock.close()
    return {
        "closed": closed,
        "held_s": held,
        "bytes_trickled": sent,
        "legit_driver_during": during,
    }


def oversized(emu: Emulator) -> dict[str, Any]:
    """Length prefixes just over and far over `MAX_FRAME`, and the largest legal frame."""
    out: dict[str, Any] = {}
    for prefix in (MAX_FRAME + 1, 0xFFFF):
        with socket.create_connection((emu.ip, TCP_PORT), timeout=2.0) as sock:
            sock.sendall(prefix.to_bytes(2, "little") + bytes(64))
            out[f"prefix_{prefix}_closed"] = _closed(sock, 2.0)
    with socket.create_connection((emu.ip, TCP_PORT), timeout=2.0) as sock:
        sock.sendall(frame(b"\x02\x0b" + bytes(MAX_FRAME - 2)))
        sock.settimeout(2.0)
        out["largest_frame_reply"] = sock.recv(16).hex()
        sock.shutdown(socket.SHUT_WR)
        _closed(sock, 2.0)
    time.sleep(0.1)
    out["tcp_malformed"] = status(emu)["arms"][0]["counters"]["tcp_malformed"]
    out["log"] = [e["msg"] for e in emu.events("tcp_oversized")]
    return out


def lab_oversized(emu: Emulator) -> dict[str, Any]:
    """A 2 MiB msgpack bin on the lab port, then a 900 kB message that is legal."""
    with socket.create_connection(("127.0.0.1", emu.lab_port), timeout=5.0) as sock:
        with contextlib.suppress(OSError):  # the daemon may stop reading once it refused
            sock.sendall(b"\xc6" + (2 << 20).to_bytes(4, "big") + bytes(1_200_000))
        reply = sock.recv(65536)
        closed = _closed(sock, 3.0)
    with socket.create_connection(("127.0.0.1", emu.lab_port), timeout=5.0) as sock:
        sock.sendall(pack({"op": "status", "pad": bytes(900_000)}))
        legal = sock.recv(65536)
    return {
        "reply": reply[:120].decode("utf-8", "replace"),
        "closed": closed,
        "legal_900k_answered": b"ok" in legal,
    }
