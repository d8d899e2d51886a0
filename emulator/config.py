"""What the daemon is told to be: from the command line, a TOML file, or both."""

from __future__ import annotations

import argparse
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from protocol.lab import LAB_PORT, ImpairmentSpec
from protocol.wire import FirmwareVersion


@dataclass(frozen=True)
class ArmConfig:
    ip: str = "127.0.0.1"
    plant: str = "wxai"
    payload_kg: float = 0.2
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
    seed: int = 0
    watchdog: str = "hold"
    watchdog_ms: float = 100.0
    log_level: str = "info"
    tcp_port: int = 50001
    udp_port: int = 50000


PLANTS = ("wxai", "double-integrator")


def firmware_for(text: str) -> FirmwareVersion:
    """'1.10' means the newest firmware of that line the emulator knows (x.y.1 for 1.11)."""
    version = FirmwareVersion.parse(text)
    if version.major != 1 or version.minor not in (9, 10, 11):
        raise argparse.ArgumentTypeError(f"firmware {text}: only 1.9, 1.10 and 1.11 are spoken")
    if text.count(".") == 1:
        version = FirmwareVersion(1, version.minor, {9: 4, 10: 0, 11: 1}[version.minor])
    return version


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="inerve-emulator",
        description="Emulate WidowX AI iNerve arm controllers (TCP 50001, UDP 50000).",
    )
    p.add_argument("--config", type=Path, help="TOML file; flags given on the command line win")
    p.add_argument("--arm-ip", action="append", help="serve an arm on this address (repeatable)")
    p.add_argument("--plant", choices=PLANTS, help="physics behind the controller (default wxai)")
    p.add_argument("--payload-kg", type=float, help="mass at the tool (default 0.2)")
    p.add_argument("--end-effector", help="boot end effector (default wxai_v0_follower)")
    p.add_argument("--clock", choices=("realtime", "virtual"))
    p.add_argument("--rate-hz", type=float, help="firmware loop rate (default 500)")
    p.add_argument(
        "--firmware-version", type=firmware_for, help="1.9, 1.10 or 1.11 (default 1.11.1)"
    )
    p.add_argument("--lab-host", help="lab control plane address (default 127.0.0.1)")
    p.add_argument("--lab-port", type=int, help=f"lab control plane port (default {LAB_PORT})")
    p.add_argument("--lab-token", help="token every lab request must carry")
    p.add_argument("--seed", type=int, help="seed of every random stream (default 0)")
    p.add_argument("--watchdog", choices=("hold", "idle", "error"), help="on real-time silence")
    p.add_argument("--watchdog-ms", type=float, help="silence before the watchdog acts")
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"))
    for direction in ("", "uplink-", "downlink-"):
        what = direction.rstrip("-") or "both directions"
        p.add_argument(f"--{direction}latency-ms", type=float, help=f"delay, {what}")
        p.add_argument(f"--{direction}jitter-ms", type=float, help=f"jitter, {what}")
        p.add_argument(f"--{direction}loss-pct", type=float, help=f"random loss, {what}")
    p.add_argument("--jitter-distribution", choices=("uniform", "normal", "pareto", "paretonormal"))
    return p


def _impairment(base: ImpairmentSpec, table: dict[str, Any]) -> ImpairmentSpec:
    return ImpairmentSpec.from_dict({**base.to_dict(), **table})


def load(argv: list[str] | None = None) -> DaemonConfig:
    args = parser().parse_args(argv)
    table: dict[str, Any] = {}
    if args.config is not None:
        table = tomllib.loads(args.config.read_text())
    return merge(table, args)


def merge(table: dict[str, Any], args: argparse.Namespace) -> DaemonConfig:
    """TOML first, then flags. `[[arm]]` tables describe arms; top-level keys are defaults."""
    top = {k: v for k, v in table.items() if k not in ("arm", "impairment")}
    cfg = DaemonConfig()
    simple = {
        "clock": "clock",
        "rate_hz": "rate_hz",
        "lab_host": "lab_host",
        "lab_port": "lab_port",
        "lab_token": "lab_token",
        "seed": "seed",
        "watchdog": "watchdog",
        "watchdog_ms": "watchdog_ms",
        "log_level": "log_level",
    }
    updates: dict[str, Any] = {}
    for key, attr in simple.items():
        if key in top:
            updates[attr] = top[key]
        value = getattr(args, key, None)
        if value is not None:
            updates[attr] = value
    if "firmware_version" in top:
        updates["firmware"] = firmware_for(str(top["firmware_version"]))
    if args.firmware_version is not None:
        updates["firmware"] = args.firmware_version
    cfg = replace(cfg, **updates)

    impairment = table.get("impairment", {})
    up = _impairment(
        ImpairmentSpec(), {**impairment.get("both", {}), **impairment.get("uplink", {})}
    )
    down = _impairment(
        ImpairmentSpec(), {**impairment.get("both", {}), **impairment.get("downlink", {})}
    )
    flag_map = {"latency_ms": "delay_ms", "jitter_ms": "jitter_ms", "loss_pct": "loss_pct"}
    for flag, key in flag_map.items():
        both = getattr(args, flag)
        for direction in ("uplink", "downlink"):
            value = getattr(args, f"{direction}_{flag}")
            value = both if value is None else value
            if value is None:
                continue
            if direction == "uplink":
                up = _impairment(up, {key: value})
            else:
                down = _impairment(down, {key: value})
    if args.jitter_distribution:
        up = _impairment(up, {"distribution": args.jitter_distribution})
        down = _impairment(down, {"distribution": args.jitter_distribution})

    defaults = ArmConfig(
        plant=args.plant or top.get("plant", "wxai"),
        payload_kg=args.payload_kg
        if args.payload_kg is not None
        else float(top.get("payload_kg", 0.2)),
        end_effector=args.end_effector or top.get("end_effector", "wxai_v0_follower"),
        uplink=up,
        downlink=down,
    )
    arms: list[ArmConfig] = []
    if args.arm_ip:
        arms = [replace(defaults, ip=ip) for ip in args.arm_ip]
    elif table.get("arm"):
        for entry in table["arm"]:
            imp = entry.get("impairment", {})
            arms.append(
                replace(
                    defaults,
                    ip=entry.get("ip", "127.0.0.1"),
                    plant=entry.get("plant", defaults.plant),
                    payload_kg=float(entry.get("payload_kg", defaults.payload_kg)),
                    end_effector=entry.get("end_effector", defaults.end_effector),
                    uplink=_impairment(up, {**imp.get("both", {}), **imp.get("uplink", {})}),
                    downlink=_impairment(down, {**imp.get("both", {}), **imp.get("downlink", {})}),
                )
            )
    else:
        arms = [replace(defaults, ip=top.get("arm_ip", "127.0.0.1"))]
    for arm in arms:
        if arm.plant not in PLANTS:
            raise SystemExit(f"plant {arm.plant!r}: expected one of {', '.join(PLANTS)}")
    if len({a.ip for a in arms}) != len(arms):
        raise SystemExit("each arm needs its own address (the driver cannot choose ports)")
    if cfg.lab_host not in ("127.0.0.1", "::1", "localhost") and not cfg.lab_token:
        raise SystemExit(
            f"--lab-host {cfg.lab_host}: a lab reachable off this host needs --lab-token"
        )
    return replace(cfg, arms=tuple(arms))
