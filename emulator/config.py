"""What the daemon is told to be: from the command line, a TOML file, or both.

Precedence, lowest first: the built-in defaults, the TOML file's top level, its
`[impairment.both|uplink|downlink]` tables, an `[[arm]]` table's own keys and impairment, then
the command-line flags (a flag always wins, and applies to every arm).
"""

from __future__ import annotations

import argparse
import ipaddress
import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from protocol.compat import tomllib
from protocol.errors import ProtocolError
from protocol.lab import DISTRIBUTIONS, LAB_PORT, ImpairmentSpec
from protocol.wire import FirmwareVersion

TOKEN_ENV = "INERVE_LAB_TOKEN"
"""Environment variable read when `--lab-token` is not given (keeps the token out of `ps`)."""


@dataclass(frozen=True)
class ArmConfig:
    ip: str = "127.0.0.1"
    plant: str = "wxai"
    payload_kg: float = 0.0
    """None by default, as the vendor ships the arm: an experiment that needs a payload sets it."""
    end_effector: str = "wxai_v0_follower"
    uplink: ImpairmentSpec = ImpairmentSpec()
    downlink: ImpairmentSpec = ImpairmentSpec()


@dataclass(frozen=True)
class DaemonConfig:
    arms: tuple[ArmConfig, ...] = (ArmConfig(),)
    clock: str = "realtime"
    rate_hz: float = 500.0
    firmware: FirmwareVersion = FirmwareVersion(1, 11, 1)
    lab_host: str = "127.0.0.1"
    lab_port: int = LAB_PORT
    lab_token: str | None = None
    lab_enabled: bool = True
    """False: only the controller's own ports, as on hardware (`--no-lab`)."""
    seed: int = 0
    watchdog: str = "hold"
    watchdog_ms: float = 100.0
    log_level: str = "info"
    tcp_port: int = 50001
    udp_port: int = 50000


PLANTS = ("wxai", "double-integrator")
DIRECTION_PREFIXES = {"": "both directions", "uplink-": "uplink", "downlink-": "downlink"}
"""Flag prefixes: none means both directions; a named direction wins over the unprefixed flag."""

_SIMPLE = (
    "clock",
    "rate_hz",
    "lab_host",
    "lab_port",
    "lab_token",
    "lab_enabled",
    "seed",
    "watchdog",
    "watchdog_ms",
    "log_level",
)
_TOP_KEYS = {*_SIMPLE, "firmware_version", "plant", "payload_kg", "end_effector", "arm_ip"}
_ARM_KEYS = {"ip", "plant", "payload_kg", "end_effector", "impairment"}
_IMPAIRMENT_TABLES = {"both", "uplink", "downlink"}

EPILOG = """\
impairment (tc-netem's vocabulary, applied in user space to the daemon's own datagrams;
uplink = host -> controller, downlink = controller -> host): each flag exists unprefixed
(both directions) and as --uplink-... / --downlink-... (that direction only, wins):
  --latency-ms/--delay-ms MS      netem `delay`
  --jitter-ms MS                  netem `delay ... JITTER`
  --jitter-distribution NAME      netem `distribution` (uniform, normal, pareto, paretonormal)
  --correlation-pct PCT           netem delay correlation (each jitter draw leans on the last)
  --loss-pct PCT                  netem `loss random PCT`
  --loss-gemodel P [R [1-H [1-K]]] netem `loss gemodel`: Gilbert-Elliott bursts, percentages:
                                  P good->bad, R bad->good (default 100), 1-H loss in the bad
                                  state (default 100), 1-K loss in the good state (default 0)
  --duplicate-pct PCT             netem `duplicate PCT`
  --reorder / --no-reorder        let jitter reorder datagrams (netem's tfifo); by default the
                                  path stays FIFO like a cable: jitter never reorders
Draws are seeded by --seed (one independent stream per arm and direction). In the virtual
clock delays are exact; in realtime a timerfd releases each delayed datagram when due.

TOML (--config): top-level keys are the long flags with underscores (clock, rate_hz, seed,
plant, payload_kg, watchdog, watchdog_ms, lab_host, lab_port, lab_token, firmware_version,
arm_ip, ...); impairments in [impairment.both], [impairment.uplink], [impairment.downlink]
with the lab's keys (delay_ms, jitter_ms, distribution, correlation_pct, loss_pct,
loss_model = "random"|"gilbert_elliott", ge_p_pct, ge_r_pct, ge_loss_bad_pct,
ge_loss_good_pct, duplicate_pct, reorder); one [[arm]] table per arm (ip, plant, payload_kg,
end_effector, and [arm.impairment.uplink] ...). Example:

  clock = "virtual"
  seed = 7
  [impairment.uplink]
  delay_ms = 40
  jitter_ms = 5
  [[arm]]
  ip = "127.0.0.2"
  [[arm]]
  ip = "127.0.0.3"
  plant = "double-integrator"
  [arm.impairment.both]
  loss_pct = 2
"""


def firmware_for(text: str) -> FirmwareVersion:
    """'1.10' means the newest firmware of that line the emulator knows (x.y.1 for 1.11)."""
    version = FirmwareVersion.parse(text)
    if version.major != 1 or version.minor not in (9, 10, 11):
        raise argparse.ArgumentTypeError(f"firmware {text}: only 1.9, 1.10 and 1.11 are spoken")
    if text.count(".") == 1:
        version = FirmwareVersion(1, version.minor, {9: 4, 10: 0, 11: 1}[version.minor])
    return version


def _percent(text: str) -> float:
    try:
        value = float(text.rstrip("%"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a percentage") from None
    if not 0.0 <= value <= 100.0:
        raise argparse.ArgumentTypeError(f"{text}: a percentage is within [0, 100]")
    return value


def _milliseconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of milliseconds") from None
    if not 0.0 <= value <= 60_000.0:
        raise argparse.ArgumentTypeError(f"{text}: milliseconds within [0, 60000]")
    return value


def add_impairment_flags(
    p: argparse.ArgumentParser | argparse._ArgumentGroup, prefix: str = "", what: str = ""
) -> None:
    """The netem-vocabulary flags of one direction (`prefix` "uplink-"…), shared with the lab
    CLI's `set-impairment`. Every flag defaults to None so only what was given is applied."""
    d = prefix.replace("-", "_")
    suffix = f", {what}" if what else ""
    p.add_argument(
        f"--{prefix}latency-ms",
        f"--{prefix}delay-ms",
        dest=f"{d}delay_ms",
        type=_milliseconds,
        metavar="MS",
        help=f"one-way delay (netem delay){suffix}",
    )
    p.add_argument(
        f"--{prefix}jitter-ms",
        dest=f"{d}jitter_ms",
        type=_milliseconds,
        metavar="MS",
        help=f"jitter around the delay{suffix}",
    )
    p.add_argument(
        f"--{prefix}jitter-distribution",
        f"--{prefix}distribution",
        dest=f"{d}distribution",
        choices=DISTRIBUTIONS,
        help=f"jitter distribution (default uniform){suffix}",
    )
    p.add_argument(
        f"--{prefix}correlation-pct",
        dest=f"{d}correlation_pct",
        type=_percent,
        metavar="PCT",
        help=f"jitter correlation with the previous draw{suffix}",
    )
    p.add_argument(
        f"--{prefix}loss-pct",
        dest=f"{d}loss_pct",
        type=_percent,
        metavar="PCT",
        help=f"random (Bernoulli) loss{suffix}",
    )
    p.add_argument(
        f"--{prefix}loss-gemodel",
        dest=f"{d}loss_gemodel",
        type=_percent,
        nargs="+",
        metavar="PCT",
        help=f"Gilbert-Elliott burst loss: P [R [1-H [1-K]]]{suffix}",
    )
    p.add_argument(
        f"--{prefix}duplicate-pct",
        dest=f"{d}duplicate_pct",
        type=_percent,
        metavar="PCT",
        help=f"duplication{suffix}",
    )
    p.add_argument(
        f"--{prefix}reorder",
        dest=f"{d}reorder",
        action="store_const",
        const=True,
        help=f"allow jitter to reorder datagrams{suffix}",
    )
    p.add_argument(
        f"--{prefix}no-reorder",
        dest=f"{d}reorder",
        action="store_const",
        const=False,
        help=f"keep the path FIFO, like a cable (the default){suffix}",
    )


def impairment_updates(args: argparse.Namespace, prefix: str = "") -> dict[str, Any]:
    """The `ImpairmentSpec` keys the flags of `prefix` set (nothing for flags not given)."""
    d = prefix.replace("-", "_")
    out: dict[str, Any] = {}
    for key in ("delay_ms", "jitter_ms", "distribution", "correlation_pct", "duplicate_pct"):
        value = getattr(args, f"{d}{key}", None)
        if value is not None:
            out[key] = value
    if getattr(args, f"{d}reorder", None) is not None:
        out["reorder"] = bool(getattr(args, f"{d}reorder"))
    loss = getattr(args, f"{d}loss_pct", None)
    gemodel = getattr(args, f"{d}loss_gemodel", None)
    if loss is not None and gemodel is not None:
        raise SystemExit(f"--{prefix}loss-pct and --{prefix}loss-gemodel: choose one loss model")
    if loss is not None:
        out.update(loss_model="random", loss_pct=loss)
    if gemodel is not None:
        if not 1 <= len(gemodel) <= 4:
            raise SystemExit(f"--{prefix}loss-gemodel: P [R [1-H [1-K]]], got {len(gemodel)}")
        given: list[float] = [float(x) for x in gemodel]
        p, r, bad, good = [*given, *(100.0, 100.0, 0.0)[len(given) - 1 :]]
        out.update(
            loss_model="gilbert_elliott",
            ge_p_pct=p,
            ge_r_pct=r,
            ge_loss_bad_pct=bad,
            ge_loss_good_pct=good,
        )
    return out


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="inerve-emulator",
        description="Emulate WidowX AI iNerve arm controllers (TCP 50001, UDP 50000).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", type=Path, help="TOML file; flags given on the command line win")
    p.add_argument(
        "--arm-ip",
        action="append",
        help="serve an arm on this address (repeatable: one plant, firmware, impairment and "
        "counters per address; the driver's ports are fixed, so each arm needs its own)",
    )
    p.add_argument("--plant", choices=PLANTS, help="physics behind the controller (default wxai)")
    p.add_argument(
        "--payload-kg",
        type=float,
        help="mass at the tool that the controller is not told of (default 0, as shipped)",
    )
    p.add_argument("--end-effector", help="boot end effector (default wxai_v0_follower)")
    p.add_argument(
        "--clock",
        choices=("realtime", "virtual"),
        help="realtime (timerfd, default) or virtual (time moves only on the lab's advance)",
    )
    p.add_argument("--rate-hz", type=float, help="firmware loop rate (default 500)")
    p.add_argument(
        "--firmware-version", type=firmware_for, help="1.9, 1.10 or 1.11 (default 1.11.1)"
    )
    p.add_argument(
        "--lab-host",
        help="lab control plane address (default 127.0.0.1; any non-loopback address needs "
        "--lab-token)",
    )
    p.add_argument(
        "--no-lab",
        dest="lab_enabled",
        action="store_false",
        default=None,
        help="serve only the controller's ports (TCP 50001, UDP 50000), as a real arm does",
    )
    p.add_argument("--lab-port", type=int, help=f"lab control plane port (default {LAB_PORT})")
    p.add_argument(
        "--lab-token", help=f"token every lab request must carry (default: ${TOKEN_ENV})"
    )
    p.add_argument("--seed", type=int, help="seed of every random stream (default 0)")
    p.add_argument(
        "--watchdog",
        choices=("hold", "idle", "error"),
        help="what the firmware does after --watchdog-ms without real-time inputs. Default "
        "hold, like the vendor's firmware 1.11: it watches only the TCP connection and keeps "
        "applying the last input while TCP is up (losing TCP always idles the joints). idle: "
        "every joint idles; error: latch an error state (the joints idle until cleared)",
    )
    p.add_argument(
        "--watchdog-ms", type=float, help="silence before the watchdog acts (default 100)"
    )
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"))
    impairment = p.add_argument_group("impairment (see below)")
    for prefix, what in DIRECTION_PREFIXES.items():
        add_impairment_flags(impairment, prefix, what)
    return p


def load(argv: list[str] | None = None) -> DaemonConfig:
    args = parser().parse_args(argv)
    table: dict[str, Any] = {}
    if args.config is not None:
        try:
            table = tomllib.loads(args.config.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise SystemExit(f"--config {args.config}: {exc}") from None
    return merge(table, args)


def _spec(base: ImpairmentSpec, *layers: dict[str, Any], what: str) -> ImpairmentSpec:
    merged = base.to_dict()
    for layer in layers:
        merged.update(layer)
    try:
        return ImpairmentSpec.from_dict(merged)
    except ProtocolError as exc:
        raise SystemExit(f"{what}: {exc}") from None


def _impairment_tables(table: Any, where: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """The (uplink, downlink) layers of one `impairment` TOML table."""
    if not isinstance(table, dict) or set(table) - _IMPAIRMENT_TABLES:
        raise SystemExit(f"{where}: expected tables named {', '.join(sorted(_IMPAIRMENT_TABLES))}")
    for name, sub in table.items():
        if not isinstance(sub, dict):
            raise SystemExit(f"{where}.{name}: expected a table")
    both = table.get("both", {})
    return {**both, **table.get("uplink", {})}, {**both, **table.get("downlink", {})}


def is_loopback_host(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a name that might resolve anywhere


def merge(table: dict[str, Any], args: argparse.Namespace) -> DaemonConfig:
    """TOML first, then flags. `[[arm]]` tables describe arms; top-level keys are defaults."""
    unknown = set(table) - _TOP_KEYS - {"arm", "impairment"}
    if unknown:
        raise SystemExit(f"config: unknown keys {sorted(unknown)}; known: {sorted(_TOP_KEYS)}")
    top = {k: v for k, v in table.items() if k not in ("arm", "impairment")}
    updates: dict[str, Any] = {}
    for key in _SIMPLE:
        if key in top:
            updates[key] = top[key]
        value = getattr(args, key, None)
        if value is not None:
            updates[key] = value
    if "lab_token" not in updates and os.environ.get(TOKEN_ENV):
        updates["lab_token"] = os.environ[TOKEN_ENV]
    if "firmware_version" in top:
        updates["firmware"] = firmware_for(str(top["firmware_version"]))
    if args.firmware_version is not None:
        updates["firmware"] = args.firmware_version
    cfg = replace(DaemonConfig(), **updates)

    toml_up, toml_down = _impairment_tables(table.get("impairment", {}), "impairment")
    both = impairment_updates(args)
    flags_up = {**both, **impairment_updates(args, "uplink-")}
    flags_down = {**both, **impairment_updates(args, "downlink-")}

    defaults = ArmConfig(
        plant=args.plant or top.get("plant", "wxai"),
        payload_kg=args.payload_kg
        if args.payload_kg is not None
        else float(top.get("payload_kg", 0.0)),
        end_effector=args.end_effector or top.get("end_effector", "wxai_v0_follower"),
    )
    entries: list[dict[str, Any]]
    if args.arm_ip:
        entries = [{"ip": ip} for ip in args.arm_ip]
    elif table.get("arm"):
        entries = list(table["arm"])
    else:
        ips = top.get("arm_ip", "127.0.0.1")
        entries = [{"ip": ip} for ip in ([ips] if isinstance(ips, str) else ips)]
    arms: list[ArmConfig] = []
    for n, entry in enumerate(entries):
        if not isinstance(entry, dict) or set(entry) - _ARM_KEYS:
            raise SystemExit(f"arm[{n}]: expected a table with keys {sorted(_ARM_KEYS)}")
        arm_up, arm_down = _impairment_tables(entry.get("impairment", {}), f"arm[{n}].impairment")
        ip = str(entry.get("ip", "127.0.0.1"))
        arms.append(
            replace(
                defaults,
                ip=ip,
                # Command-line flags win over the TOML's per-arm keys.
                plant=args.plant or entry.get("plant", defaults.plant),
                payload_kg=args.payload_kg
                if args.payload_kg is not None
                else float(entry.get("payload_kg", defaults.payload_kg)),
                end_effector=args.end_effector or entry.get("end_effector", defaults.end_effector),
                uplink=_spec(ImpairmentSpec(), toml_up, arm_up, flags_up, what=f"{ip} uplink"),
                downlink=_spec(
                    ImpairmentSpec(), toml_down, arm_down, flags_down, what=f"{ip} downlink"
                ),
            )
        )
    for arm in arms:
        if arm.plant not in PLANTS:
            raise SystemExit(f"plant {arm.plant!r}: expected one of {', '.join(PLANTS)}")
        try:
            ipaddress.IPv4Address(arm.ip)
        except ValueError:
            raise SystemExit(f"arm ip {arm.ip!r}: expected an IPv4 address") from None
    if len({a.ip for a in arms}) != len(arms):
        raise SystemExit("each arm needs its own address (the driver cannot choose ports)")
    if not is_loopback_host(cfg.lab_host) and not cfg.lab_token:
        raise SystemExit(
            f"--lab-host {cfg.lab_host}: a lab reachable off this host needs --lab-token"
        )
    return replace(cfg, arms=tuple(arms))
