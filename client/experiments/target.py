"""The options every experiment takes about where it runs, and the session they open.

`--target emulator|hardware|auto`, `--delay-at host|link`, `--dry-run`, the envelope's band;
`open_session(args)` turns them into a `Session` (or a one-line `SessionError`).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
from typing import Any

from protocol.lab import LAB_PORT

from ..driver import ConnectionLost
from .session import SAFE_SPEED_RAD_S, Session
from .targeting import DELAY_AT, TARGETS, SessionError, Unreachable


def add_connection_options(p: argparse.ArgumentParser) -> None:
    """Where the controller is, where its lab is (emulator), which clock and rate."""
    p.add_argument("--host", default="127.0.0.1", help="the controller's address")
    p.add_argument("--lab-host", default="127.0.0.1", help="the emulator's lab address")
    p.add_argument("--lab-port", type=int, default=LAB_PORT)
    p.add_argument(
        "--lab-token",
        default=os.environ.get("INERVE_LAB_TOKEN"),
        help="token for the emulator's lab (default: $INERVE_LAB_TOKEN)",
    )
    p.add_argument(
        "--clock",
        choices=("virtual", "realtime"),
        help="default: the emulator's own clock; realtime on hardware",
    )
    p.add_argument("--rate-hz", type=float, default=100.0, help="host loop rate")
    add_target_options(p)


def add_target_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("target and safety")
    g.add_argument(
        "--target",
        choices=TARGETS,
        default="emulator",
        help="emulator (its lab required), hardware (the wire protocol only: a real arm), "
        "auto (the emulator if its lab answers, else hardware)",
    )
    g.add_argument(
        "--delay-at",
        choices=DELAY_AT,
        help="where a command delay is injected: host (a FIFO in the client; the only choice "
        "on hardware) or link (the emulator's uplink; the default there)",
    )
    g.add_argument(
        "--dry-run",
        action="store_true",
        help="print the plan (poses, gains, durations, bands) and exit without connecting",
    )
    g.add_argument(
        "--band-rad",
        type=float,
        help="safety envelope: a run is stopped before its error leaves ±this (rad) about the "
        "reference",
    )
    g.add_argument(
        "--velocity-fraction",
        type=float,
        help="safety envelope: ... or its speed passes this fraction (0-1) of the velocity limit",
    )
    g.add_argument(
        "--no-envelope",
        action="store_true",
        help="emulator only: run without the safety envelope (refused on hardware)",
    )


async def open_session(args: argparse.Namespace) -> Session:
    if args.no_envelope and args.target == "hardware":
        raise SessionError("--no-envelope is refused on hardware")
    try:
        session = await _open(args)
    except (OSError, asyncio.TimeoutError, ConnectionLost) as exc:
        where = args.host if args.target == "hardware" else f"{args.host} or its lab"
        raise Unreachable(f"no controller answered at {where}: {exc}") from None
    if session.hardware and args.no_envelope:
        await session.close()
        raise SessionError("--no-envelope is refused on hardware")
    return session


async def _open(args: argparse.Namespace) -> Session:
    return await Session.open(
        args.host,
        args.lab_host,
        args.lab_port,
        args.clock,
        args.rate_hz,
        args.lab_token,
        target=args.target,
        delay_at=args.delay_at,
        band_rad=args.band_rad,
        velocity_fraction=args.velocity_fraction,
        envelope=not args.no_envelope,
    )


def plan_header(args: argparse.Namespace) -> dict[str, Any]:
    """The dry run's account of where it would run (nothing is connected to)."""
    return {
        "dry_run": True,
        "target": args.target,
        "delay_at": args.delay_at or ("host" if args.target == "hardware" else "link (emulator)"),
        "host": args.host,
        "clock": args.clock or ("realtime" if args.target == "hardware" else "the emulator's"),
        "rate_hz": args.rate_hz,
        "envelope": {
            "enabled": not args.no_envelope,
            "band_rad": args.band_rad,
            "velocity_fraction": args.velocity_fraction,
            "velocity_limit": "read from the controller's joint_limits when the session opens",
        },
        "start_move": (
            f"position mode, from the measured pose, peak {SAFE_SPEED_RAD_S:g} rad/s"
            if args.target != "emulator"
            else "the lab's reset (hardware: a position-mode move)"
        ),
        "stop": "position hold at the measured pose, then idle (also on Ctrl-C or an error)",
    }


def format_plan(plan: dict[str, Any]) -> str:
    return "dry run: nothing connected, nothing moved\n" + json.dumps(plan, indent=1)
