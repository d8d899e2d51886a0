"""`python -m emulator.lab`: see and bend a running emulator from a shell, over its lab port.

    python -m emulator.lab status                    # a readable summary; --json: the raw reply
    python -m emulator.lab set-impairment --direction uplink --delay-ms 40 --jitter-ms 5 \
        --loss-pct 2
    python -m emulator.lab fault inject free_spin --joint 2
    python -m emulator.lab fault clear all
    python -m emulator.lab payload 0.5 --arm 127.0.0.3
    python -m emulator.lab watchdog idle --timeout-ms 100
    python -m emulator.lab timing-reset               # end a timing phase: its figures, then anew

A plain blocking socket client (the daemon's side is `Daemon.lab_request`): this module needs
neither asyncio nor the `client` package, so it runs beside any daemon. `set-impairment` changes
only the parameters given (the rest of the direction's impairment stays) unless `--clean`.
Exit status: 0 done, 1 the lab refused (its reason on stderr), 2 usage, 3 no lab reachable.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import socket
import sys
from typing import Any

import msgpack

from protocol.lab import (
    ADVANCE_DT_S,
    FAULT_KINDS,
    SUBSCRIBE_RATE_HZ,
    TOPICS,
    WATCHDOG_ACTIONS,
    ImpairmentSpec,
    pack,
)
from protocol.settings import EXIT_USAGE, PAYLOAD_KG, WATCHDOG_MS, ConfigError, Parser, Setting

from .config import TOKEN_ENV, add_impairment_flags, impairment_updates
from .settings import LAB_HOST, LAB_PORT

TIMEOUT_S = Setting("timeout", float, 10.0, "seconds to wait for the lab", "s", 0.0, 3600.0, True)
COUNT = Setting("count", int, 0, "stop after N samples (0: never)", "", 0, 2**31)
JOINT = Setting("joint", int, None, "joint index, 0-6 (clear: default every joint)", "", 0, 6)


class LabRefused(RuntimeError):
    """The lab answered `ok: false`."""


class LabConnection:
    """One blocking connection; `call` sends a request and returns its reply."""

    def __init__(self, host: str, port: int, token: str | None, timeout_s: float = 10.0) -> None:
        self.token = token
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        self.unpacker = msgpack.Unpacker(raw=False, strict_map_key=False)
        self._ids = itertools.count(1)

    def call(self, op: str, **fields: Any) -> dict[str, Any]:
        request_id = next(self._ids)
        message = {"op": op, "id": request_id, **{k: v for k, v in fields.items() if v is not None}}
        if self.token is not None:
            message["token"] = self.token
        self.sock.sendall(pack(message))
        while True:
            reply = self.receive()
            if reply.get("id") in (request_id, None) and "ok" in reply:
                if not reply["ok"]:
                    raise LabRefused(str(reply.get("error", "lab request failed")))
                return reply

    def receive(self) -> dict[str, Any]:
        """The next message (a reply or a subscription sample)."""
        while True:
            for message in self.unpacker:
                if isinstance(message, dict):
                    return message
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("the lab closed the connection")
            self.unpacker.feed(chunk)

    def close(self) -> None:
        self.sock.close()


# --- readable output ---------------------------------------------------------------------------


def describe(spec: dict[str, Any]) -> str:
    """One direction's impairment in tc-netem's words ("clean" when nothing is done)."""
    s = ImpairmentSpec.from_dict(spec)
    if s.is_clean:
        return "clean"
    words = []
    if s.delay_ms or s.jitter_ms:
        words.append(f"delay {s.delay_ms:g}ms")
        if s.jitter_ms:
            words.append(f"{s.jitter_ms:g}ms")
            if s.correlation_pct:
                words.append(f"{s.correlation_pct:g}%")
            words.append(f"distribution {s.distribution}")
    if s.loss_model == "gilbert_elliott":
        words.append(
            f"loss gemodel {s.ge_p_pct:g}% {s.ge_r_pct:g}% {s.ge_loss_bad_pct:g}% "
            f"{s.ge_loss_good_pct:g}%"
        )
    elif s.loss_pct:
        words.append(f"loss random {s.loss_pct:g}%")
    if s.duplicate_pct:
        words.append(f"duplicate {s.duplicate_pct:g}%")
    words.append("reorder allowed" if s.reorder else "fifo")
    return " ".join(words)


def _faults(faults: dict[str, Any]) -> str:
    parts = [f"{k} joint(s) {v}" for k in ("free_spin", "stuck") if (v := faults.get(k))]
    for key, label in (
        ("encoder_noise_std", "encoder noise"),
        ("encoder_bias", "encoder bias"),
        ("overheat_rate", "overheat"),
    ):
        parts += [f"{label} j{j} {x:g}" for j, x in enumerate(faults.get(key, [])) if x]
    return ", ".join(parts) or "none"


def _ms(timing: dict[str, Any], key: str, prefix: str = "lateness_ms_") -> str:
    value = timing.get(f"{prefix}{key}")
    return "-" if value is None else f"{value:.3f}"


def summary(reply: dict[str, Any]) -> str:
    """`status` for a person."""
    t = reply["timing"]
    lines = [
        f"emulator  {reply['clock']} clock, now {reply['now_s']:.3f} s, {reply['rate_hz']:g} Hz, "
        f"firmware {reply['firmware']}",
        f"loop      {t['ticks']} ticks, {t['missed']} missed in {t.get('elapsed_s', 0.0):.3f} s "
        f"(since start or timing reset); wake-up lateness p50 {_ms(t, 'p50')} p99 "
        f"{_ms(t, 'p99')} max {_ms(t, 'max')} ms, stalls p99 {_ms(t, 'stall_ms_p99', '')} max "
        f"{_ms(t, 'stall_ms_max', '')} ms over the last {t['samples']} wake-ups"
        + ("" if t.get("window_complete", True) else f" ({t['window_missed']} missed in them)"),
    ]
    if reply.get("timing_reset"):
        lines.append("          (timing window reset: a new one starts now)")
    for arm in reply["arms"]:
        d = arm["datagrams"]
        peer = arm.get("tcp_peer")
        endpoint = arm.get("endpoint")
        lines += [
            f"arm {arm.get('index', '?')}     {arm['ip']}  error: {arm['error_state']}"
            + ("" if arm["error_state"] == "none" else f" ({arm['error_information']})"),
            f"  modes     {' '.join(arm['modes'])}"
            + (
                ""
                if arm["effective_modes"] == arm["modes"]
                else f"  (in effect: {' '.join(arm['effective_modes'])})"
            ),
            "  driver    "
            + (f"tcp {peer[0]}:{peer[1]}" if peer else "none")
            + (f", real-time endpoint {endpoint[0]}:{endpoint[1]}" if endpoint else ""),
            "  firmware  "
            + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in arm["firmware"].items()),
            f"  datagrams in {d['in']}, out {d['out']}, dropped {d['dropped']}, delayed "
            f"{d['delayed']}, duplicated {d['duplicated']}, rejected {d['rejected']}"
            + (f", send failed {d['send_failed']}" if d.get("send_failed") else ""),
            f"  uplink    {describe(arm['uplink']['impairment'])}",
            f"  downlink  {describe(arm['downlink']['impairment'])}",
            f"  watchdog  {arm['watchdog']['action']} after {arm['watchdog']['timeout_ms']:g} ms",
            f"  faults    {_faults(arm['faults'])}",
        ]
    return "\n".join(lines)


# --- commands ------------------------------------------------------------------------------------


def _arm(text: str | None) -> int | str | None:
    if text is None:
        return None
    return int(text) if text.isdigit() else text


def set_impairment(lab: LabConnection, args: argparse.Namespace) -> dict[str, Any]:
    updates = impairment_updates(args)
    current = lab.call("get_impairment", arm=args.arm)
    directions = ("uplink", "downlink") if args.direction == "both" else (args.direction,)
    specs = {
        d: {**(ImpairmentSpec().to_dict() if args.clean else current[d]), **updates}
        for d in directions
    }
    if len(specs) == 2 and specs["uplink"] == specs["downlink"]:
        return lab.call(
            "set_impairment", impairment=specs["uplink"], direction="both", arm=args.arm
        )
    reply: dict[str, Any] = {}
    for direction, spec in specs.items():
        reply = lab.call("set_impairment", impairment=spec, direction=direction, arm=args.arm)
    return reply


def run(args: argparse.Namespace, lab: LabConnection) -> dict[str, Any]:
    arm = args.arm
    if args.command == "status":
        return lab.call("status", arm=arm, reset_timing=args.reset_timing or None)
    if args.command == "timing-reset":
        return lab.call("status", arm=arm, reset_timing=True)
    if args.command == "get-impairment":
        return lab.call("get_impairment", arm=arm)
    if args.command == "set-impairment":
        return set_impairment(lab, args)
    if args.command == "fault":
        params = {
            k: v
            for k, v in (("rate", args.rate), ("std", args.std), ("bias", args.bias))
            if v is not None
        }
        if args.cool:
            params["cool"] = 1.0
        return lab.call(
            "fault",
            action=args.action,
            kind=args.kind,
            joint=args.joint,
            params=params or None,
            arm=arm,
        )
    if args.command == "payload":
        return lab.call("payload", kg=args.kg, arm=arm)
    if args.command == "reset":
        return lab.call("reset", arm=arm)
    if args.command == "watchdog":
        return lab.call("watchdog", action=args.action, timeout_ms=args.timeout_ms, arm=arm)
    if args.command == "advance":
        return lab.call("advance", dt_s=args.dt_s, expect_inputs=args.expect_inputs, arm=arm)
    raise AssertionError(args.command)  # pragma: no cover


def subscribe(args: argparse.Namespace, lab: LabConnection) -> None:
    """Print `--count` samples (0: until interrupted) as JSON lines."""
    lab.call("subscribe", rate_hz=args.rate_hz, topics=args.topics, arm=args.arm)
    for n in itertools.count(1):
        print(json.dumps(lab.receive()), flush=True)
        if args.count and n >= args.count:
            return


def render(args: argparse.Namespace, reply: dict[str, Any]) -> str:
    if args.json:
        return json.dumps(reply, indent=2)
    if args.command in ("status", "timing-reset"):
        return summary(reply)
    if args.command in ("get-impairment", "set-impairment"):
        return "\n".join(f"{d:9} {describe(reply[d])}" for d in ("uplink", "downlink"))
    if args.command == "fault":
        return f"faults    {_faults(reply['faults'])}"
    body = {k: v for k, v in reply.items() if k not in ("ok", "id")}
    return " ".join(f"{k} {v}" for k, v in body.items()) or "done"


def parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="python -m emulator.lab",
        description="Talk to a running emulator's lab control plane (msgpack over TCP).",
    )
    LAB_HOST.add_to(p, default=LAB_HOST.default, help="default 127.0.0.1")
    LAB_PORT.add_to(p, default=LAB_PORT.default)
    p.add_argument("--lab-token", default=os.environ.get(TOKEN_ENV), help=f"default ${TOKEN_ENV}")
    p.add_argument("--arm", type=_arm, help="IP address or index of the arm (default: arm 0)")
    p.add_argument("--json", action="store_true", help="print the raw reply as JSON")
    TIMEOUT_S.add_to(p, default=TIMEOUT_S.default)
    sub = p.add_subparsers(dest="command", required=True)

    status = sub.add_parser("status", help="daemon and arm status (every arm unless --arm)")
    status.add_argument("--reset-timing", action="store_true", help="start a new timing window")
    sub.add_parser("timing-reset", help="the timing window's figures, then start a new one")
    sub.add_parser("get-impairment", help="one arm's impairment, both directions")

    imp = sub.add_parser(
        "set-impairment",
        help="change one arm's impairment (only the parameters given)",
        description="Flags in tc-netem's vocabulary; see `python -m emulator --help`.",
    )
    imp.add_argument("--direction", choices=("uplink", "downlink", "both"), default="both")
    imp.add_argument("--clean", action="store_true", help="start from no impairment")
    add_impairment_flags(imp)

    fault = sub.add_parser("fault", help="inject or clear a fault")
    fault.add_argument("action", choices=("inject", "clear"))
    fault.add_argument("kind", choices=(*FAULT_KINDS, "all"), help="all: clear only")
    JOINT.add_to(fault)
    fault.add_argument("--rate", type=float, help="overheat: initial climb, °C/s (default 1)")
    fault.add_argument("--std", type=float, help="encoder_noise: rad (default 0.001)")
    fault.add_argument("--bias", type=float, help="encoder_bias: rad (default 0.01)")
    fault.add_argument("--cool", action="store_true", help="clear overheat: back to ambient")

    payload = sub.add_parser("payload", help="set the mass at the tool (wxai plant)")
    PAYLOAD_KG.add_to(payload, "kg", help=PAYLOAD_KG.allowed())
    sub.add_parser("reset", help="power-cycle the arm at rest (faults cleared, EEPROM kept)")

    watchdog = sub.add_parser("watchdog", help="what happens after real-time silence")
    watchdog.add_argument("action", choices=WATCHDOG_ACTIONS)
    WATCHDOG_MS.add_to(watchdog, "--timeout-ms", dest="timeout_ms", default=WATCHDOG_MS.default)

    advance = sub.add_parser("advance", help="virtual clock: run the loop DT seconds")
    ADVANCE_DT_S.add_to(advance, "dt_s", metavar="DT")
    advance.add_argument("--expect-inputs", type=int)

    stream = sub.add_parser("subscribe", help="print subscription samples as JSON lines")
    stream.add_argument("--topics", nargs="+", choices=TOPICS, default=["ticks"])
    SUBSCRIBE_RATE_HZ.add_to(stream, default=10.0)
    COUNT.add_to(stream, default=COUNT.default)
    return p


def main(argv: list[str] | None = None) -> int:
    try:
        args = parser().parse_args(argv)
        if args.command == "set-impairment":
            impairment_updates(args)  # a refused flag combination, before any connection
    except ConfigError as exc:
        print(f"python -m emulator.lab: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        lab = LabConnection(args.lab_host, args.lab_port, args.lab_token, args.timeout)
    except OSError as exc:
        print(f"error: no lab at {args.lab_host}:{args.lab_port}: {exc}", file=sys.stderr)
        return 3
    try:
        if args.command == "subscribe":
            subscribe(args, lab)
            return 0
        print(render(args, run(args, lab)))
        return 0
    except LabRefused as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except (OSError, ConnectionError) as exc:
        print(f"error: lab connection: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        return 0
    finally:
        lab.close()


if __name__ == "__main__":
    sys.exit(main())
