"""The arm experiments' command line: `python -m client arm <hover|track|payload|delay|mpc>`."""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from ... import rerun_args
from ...arm.design import Tolerances
from ...arm.viz import ArmTraceSink
from ...settings import Parser, declare
from ..report import exit_status, one_line_errors, status, table_stream, write_json
from ..session import RefusedOnHardware
from ..target import add_connection_options, format_plan, open_session, plan_header
from .common import DEFAULT_Q_GOAL, DEFAULT_Q_STAR, LESSON_PAYLOAD_KG, ArmSettings, Context
from .delay import format_delay, run_delay
from .hover import format_hover, run_hover
from .mpc import format_mpc, run_arm_mpc
from .payload import format_payload, run_payload
from .track import format_track, run_track


async def run_mpc(ctx: Context) -> dict[str, Any]:
    return await run_arm_mpc(ctx)


EXPERIMENTS: dict[str, Callable[[Context], Awaitable[dict[str, Any]]]] = {
    "hover": run_hover,
    "track": run_track,
    "payload": run_payload,
    "delay": run_delay,
    "mpc": run_mpc,
}
HARDWARE_CAPABLE = ("track", "delay")
NEEDS_LAB = {
    "hover": "pushes the arm with the emulator's disturbance op",
    "payload": "changes the plant's payload with the emulator's payload op",
    "mpc": "sets the plant at rest through the emulator's reset between its runs",
}


def plan(experiment: str, settings: ArmSettings) -> dict[str, Any]:
    """What a run would do: the poses, the controllers, the durations (no model built)."""
    out: dict[str, Any] = {
        **settings.as_dict(),
        "start_pose": list(settings.q_star),
        "approach_s": settings.approach_s,
        "hardware_capable": experiment in HARDWARE_CAPABLE,
    }
    if experiment in ("track", "delay"):
        out["q_goal"] = list(settings.q_goal)
        out["move_s"] = settings.move_s
        out["run_s"] = settings.track_lead_s + settings.move_s + settings.track_tail_s
    if experiment == "delay":
        out["delays_ms"] = list(
            range(int(settings.delay_step_ms), int(settings.max_delay_ms) + 1,
                  int(settings.delay_step_ms))
        )  # fmt: skip
        out["controllers"] = list(settings.delay_controllers)
    if experiment == "hover":
        out["disturbance_nm"] = settings.disturbance_nm
        out["run_s"] = settings.hover_s
    if experiment == "payload":
        out["payload_after_kg"] = settings.payload_after_kg
        out["controllers"] = list(settings.payload_controllers)
    return out


def format_table(result: dict[str, Any]) -> str:
    kind = result["experiment"].split()[-1]
    return {
        "hover": format_hover,
        "track": format_track,
        "payload": format_payload,
        "delay": format_delay,
        "mpc": format_mpc,
    }[kind](result)


def common_parser() -> argparse.ArgumentParser:
    """The options every client experiment takes (as `python -m client` defines them)."""
    common = argparse.ArgumentParser(add_help=False)
    add_connection_options(common)
    common.add_argument(
        "--json", type=Path, metavar="PATH", help="write the result as JSON here ('-': stdout)"
    )
    rerun_args.add_args(common)
    return common


def arm_options() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    g = p.add_argument_group("arm")
    g.add_argument(
        "--mode",
        choices=("effort", "external_effort"),
        default="effort",
        help="the joints' mode: effort (the client cancels gravity) or external_effort "
        "(the firmware does)",
    )
    g.add_argument("--payload-kg", type=float)
    g.add_argument("--plant-payload-kg", type=float)
    g.add_argument("--q-star", type=str, default=DEFAULT_Q_STAR, help="hover pose, 6 rad")
    for flag in ("--q-tol", "--v-tol", "--a-tol"):  # Bryson's tolerances
        g.add_argument(flag, type=float)
    return p


def _add_subcommands(sub: Any, shared: Sequence[argparse.ArgumentParser]) -> None:
    sub.add_parser("hover", parents=shared, help="hold q* against a 1 N·m shoulder step")
    track = sub.add_parser("track", parents=shared, help="follow a quintic joint move")
    _move_options(track)
    payload = sub.add_parser("payload", parents=shared, help="payload 0.2 → 0.5 kg mid-run")
    payload.add_argument("--payload-after-kg", type=float)
    delay = sub.add_parser("delay", parents=shared, help="critical delay per controller")
    delay.add_argument("--max-delay-ms", type=float)
    delay.add_argument("--delay-step-ms", type=float)
    delay.add_argument(
        "--motion",
        dest="delay_motion",
        choices=("track", "hover"),
        default="track",
        help="track the quintic move, or hold q* against a kick, while the delay rises",
    )
    _move_options(delay)
    sub.add_parser("mpc", parents=shared, help="6×12 LQR vs MPC on a move that saturates it")


def _move_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--q-goal", type=str, default=DEFAULT_Q_GOAL, help="the move's goal pose, 6 rad")
    p.add_argument("--move-s", type=float)


DESCRIPTION = "The coupled arm over the socket: hover, track, payload, delay."


def add_parser(
    subparsers: Any, parents: Sequence[argparse.ArgumentParser] = ()
) -> argparse.ArgumentParser:
    """`arm <hover|track|payload|delay>` under `python -m client`'s sub-parsers; `parents` are
    its common options (--host, --lab-host, --lab-port, --clock, --rate-hz, --json, rerun's flags).
    The chosen sub-command lands in `args.arm_experiment`; `run(args)` does the rest."""
    arm = subparsers.add_parser("arm", help=DESCRIPTION, description=DESCRIPTION)
    sub = arm.add_subparsers(dest="arm_experiment", required=True)
    _add_subcommands(sub, [*parents, arm_options()])
    return arm


def settings_from(args: argparse.Namespace) -> ArmSettings:
    s = ArmSettings(
        rate_hz=args.rate_hz,
        q_star=tuple(args.q_star),
        payload_kg=LESSON_PAYLOAD_KG if args.payload_kg is None else args.payload_kg,
        plant_payload_kg=args.plant_payload_kg,
        mode=args.mode,
        tolerances=Tolerances.of(args.q_tol, args.v_tol, args.a_tol),
    )
    extra: dict[str, Any] = {}
    keys = ("q_goal", "move_s", "payload_after_kg", "max_delay_ms", "delay_step_ms", "delay_motion")
    for key in keys:
        if getattr(args, key, None) is not None:
            value = getattr(args, key)
            extra[key] = tuple(value) if isinstance(value, tuple | list) else value
    return replace(s, **extra)


def _progress(enabled: bool) -> Callable[[str], None]:
    def show(message: str) -> None:
        if enabled:
            print(f"\r\033[K… {message}", end="", file=sys.stderr, flush=True)

    return show


def _refuse_on_hardware(experiment: str, args: argparse.Namespace) -> None:
    """What a real arm cannot do: the lab's ops, or guess what its gripper holds (the
    emulator's lab fits the lesson's 200 g; on a desk the model must be told the truth)."""
    if experiment not in HARDWARE_CAPABLE:
        raise RefusedOnHardware(f"arm {experiment} {NEEDS_LAB[experiment]}; a real arm has none")
    if args.plant_payload_kg is not None:
        raise RefusedOnHardware("--plant-payload-kg needs the emulator's payload op")
    if args.payload_kg is None:
        raise RefusedOnHardware(
            "on a real arm give the mass its gripper holds: --payload-kg M (0 when empty)"
        )


async def run(args: argparse.Namespace) -> dict[str, Any]:
    """Run one arm experiment as the command line asked; print its table; return the result."""
    experiment = args.arm_experiment
    settings = settings_from(args)
    out = table_stream(args.json)
    if args.target == "hardware":  # refused before anything connects, a dry run included
        _refuse_on_hardware(experiment, args)
    if args.dry_run:
        result = {
            **plan_header(args),
            "experiment": f"arm {experiment}",
            **plan(experiment, settings),
        }
        print(format_plan(result), file=out)
        write_json(args.json, result)
        return result
    session = await open_session(args)
    assert session.description is not None
    sink = ArmTraceSink(rerun_args.target(args), f"arm-{experiment}", session.description)
    session.on_run_start = sink.begin_run
    progress = _progress(sys.stderr.isatty() and args.json is None)
    try:
        if session.hardware:
            _refuse_on_hardware(experiment, args)
        ctx = Context(session, settings, sink, progress)
        result = await EXPERIMENTS[experiment](ctx)
        progress("")
        table = format_table(result)
        print(table, file=out, flush=True)
        sink.log_text(f"arm {experiment}", table)
    finally:
        await session.close()
        written = sink.close()
    if written:
        result["rerun"] = written
        status(f"traces: {written}")
    write_json(args.json, result)
    return result


def parser() -> argparse.ArgumentParser:
    """Standalone: `python -m client.experiments.arm <hover|track|payload|delay> …`."""
    p = Parser(prog="python -m client.experiments.arm", description=DESCRIPTION)
    sub = p.add_subparsers(dest="arm_experiment", required=True)
    _add_subcommands(sub, [common_parser(), arm_options()])
    return declare(p, ("arm",))


def main(argv: list[str] | None = None) -> int:
    p = parser()

    def experiment() -> int:
        args = p.parse_args(argv)  # a refused value: ConfigError, one line before any connection
        result = asyncio.run(run(args))
        return exit_status(result["experiment"], result, table_stream(args.json))

    return one_line_errors(p.prog, experiment)


if __name__ == "__main__":
    sys.exit(main())
