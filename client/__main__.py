"""`python -m client <experiment>`: the lesson's experiments against a controller."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from pathlib import Path
from typing import Any

from protocol.lab import LAB_PORT

from .experiments.session import Session
from .experiments.sweep import LESSON_R, SweepSettings, format_table, run_sweep
from .traces import TraceSink


def _progress(enabled: bool):
    def show(message: str) -> None:
        if enabled:
            print(f"\r\033[K… {message}", end="", file=sys.stderr, flush=True)

    return show


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m client", description=__doc__)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--host", default="127.0.0.1", help="the controller's address")
    common.add_argument("--lab-host", default="127.0.0.1")
    common.add_argument("--lab-port", type=int, default=LAB_PORT)
    common.add_argument("--clock", choices=("virtual", "realtime"), default="virtual")
    common.add_argument("--rate-hz", type=float, default=100.0, help="host loop rate")
    common.add_argument("--json", type=Path, help="write the result here")
    common.add_argument("--rerun", help="save:PATH.rrd | serve | connect[:URL]")
    sub = p.add_subparsers(dest="experiment", required=True)
    sweep = sub.add_parser("sweep", parents=[common], help="the Q/R sweep table")
    sweep.add_argument("--R", type=float, nargs="+", default=list(LESSON_R))
    sweep.add_argument("--q-tol", type=float, default=0.05)
    sweep.add_argument("--v-tol", type=float, default=1.0)
    sweep.add_argument("--step", type=float, default=0.05)
    return p


async def run(args: argparse.Namespace) -> dict[str, Any]:
    session = await Session.open(args.host, args.lab_host, args.lab_port, args.clock, args.rate_hz)
    sink = TraceSink(args.rerun, args.experiment)
    progress = _progress(sys.stderr.isatty() and args.json is None)
    try:
        settings = SweepSettings(
            R=tuple(args.R),
            q_tol=args.q_tol,
            v_tol=args.v_tol,
            step=args.step,
            rate_hz=args.rate_hz,
        )
        result = await run_sweep(session, settings, on_trace=sink.record, progress=progress)
        progress("")
        print(format_table(result))
    finally:
        await session.close()
        written = sink.close()
    if written:
        result["rerun"] = written
        print(f"traces: {written}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return result


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    asyncio.run(run(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
