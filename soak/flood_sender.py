"""`python -m soak.flood_sender`: a bounded UDP flood at an arm's real-time port.

Bounded in count and in time, it stops by itself, and prints one JSON line: what it sent.
Kinds: `garbage` (mutated captures and random bytes), `wellformed` (valid robot inputs that
would move every joint hard, and output requests), `burst` (well-formed, unpaced: as fast as
the socket takes them). `--bind-ip/--bind-port` choose the source: e.g. the legitimate
client's port on another loopback address (a spoof the handshake's endpoint must reject).
"""

from __future__ import annotations

import argparse
import json
import random
import socket
import sys
import time

from fuzz.mutate import Mutator
from fuzz.seeds import captures
from protocol.wire import JointInput, Mode, RobotInput, encode_udp_request

MAX_SECONDS = 60.0
MAX_COUNT = 2_000_000


def wellformed(rng: random.Random) -> list[bytes]:
    """Commands that would visibly move the arm: hard efforts on every joint, position goals,
    velocities, and bare output requests."""
    out = [b"\x01"]
    for _ in range(64):
        efforts = [rng.uniform(-20.0, 20.0) for _ in range(7)]
        out.append(
            encode_udp_request(RobotInput(tuple(JointInput.effort_command(e) for e in efforts)))
        )
        goals = [rng.uniform(-1.0, 1.0) for _ in range(7)]
        out.append(
            encode_udp_request(RobotInput(tuple(JointInput.position_command(g) for g in goals)))
        )
        out.append(
            encode_udp_request(
                RobotInput(tuple(JointInput.velocity_command(rng.uniform(-2, 2)) for _ in range(7)))
            )
        )
    out.append(
        encode_udp_request(
            RobotInput(tuple(JointInput(Mode.EFFORT, (50.0, 0, 0)) for _ in range(7)))
        )
    )
    return out


def garbage(rng: random.Random, n: int = 4096) -> list[bytes]:
    c = captures()
    mutator = Mutator([*c.udp_inputs, b"\x01"], rng.randrange(1 << 30))
    return [mutator.mutate()[1] for _ in range(n)]


def flood(
    ip: str,
    rate: float,
    seconds: float,
    kind: str,
    bind_ip: str = "127.0.0.1",
    bind_port: int = 0,
    port: int = 50000,
    seed: int = 0,
) -> dict[str, object]:
    seconds = min(seconds, MAX_SECONDS)
    count = min(MAX_COUNT, round(rate * seconds) if kind != "burst" else MAX_COUNT)
    rng = random.Random(seed)
    pool = garbage(rng) if kind == "garbage" else wellformed(rng)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
    sock.bind((bind_ip, bind_port))
    source = sock.getsockname()
    target = (ip, port)
    sent = refused = 0
    start = time.monotonic()
    end = start + seconds
    n = len(pool)
    while sent < count:
        now = time.monotonic()
        if now >= end:
            break
        due = count if kind == "burst" else min(count, int((now - start) * rate) + 1)
        while sent < due:
            try:
                sock.sendto(pool[sent % n], target)
            except (ConnectionRefusedError, BlockingIOError):
                refused += 1
            except OSError:
                refused += 1
            sent += 1
            if kind == "burst" and sent % 1024 == 0 and time.monotonic() >= end:
                break
        if kind != "burst":
            time.sleep(0.0005)
    elapsed = time.monotonic() - start
    sock.close()
    return {
        "kind": kind,
        "sent": sent,
        "send_errors": refused,
        "seconds": elapsed,
        "rate": sent / elapsed if elapsed else 0.0,
        "source": list(source),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m soak.flood_sender", description=__doc__)
    p.add_argument("--ip", required=True, help="the arm's address (loopback only)")
    p.add_argument("--rate", type=float, default=20_000.0, help="datagrams per second")
    p.add_argument("--seconds", type=float, default=10.0, help=f"at most {MAX_SECONDS:g}")
    p.add_argument("--kind", choices=("garbage", "wellformed", "burst"), default="garbage")
    p.add_argument("--bind-ip", default="127.0.0.1")
    p.add_argument("--bind-port", type=int, default=0)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    for host in (args.ip, args.bind_ip):
        if not host.startswith("127."):
            raise SystemExit(f"{host}: the flood stays on loopback")
    report = flood(
        args.ip, args.rate, args.seconds, args.kind, args.bind_ip, args.bind_port, seed=args.seed
    )
    print(json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
