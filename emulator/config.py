"""What the daemon is told to be: from the command line, a TOML file, or both.

Precedence, lowest first: the built-in defaults, the TOML file's top level, its
`[impairment.both|uplink|downlink]` tables, an `[[arm]]` table's own keys and impairment, then
the command-line flags (a flag always wins, and applies to every arm). Every value is checked
by its declaration in `emulator.settings`; a refusal raises `ConfigError` (only `__main__`
turns it into a message and an exit status).
"""

from __future__ import annotations

import argparse
import ipaddress
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from protocol.errors import ProtocolError
from protocol.lab import ImpairmentSpec
from protocol.settings import IMPAIRMENT, PAYLOAD_KG, WATCHDOG_MS, ConfigError, Parser
from protocol.wire import FirmwareVersion

from .settings import (
    ARM,
    ARM_IP,
    CLOCK,
    DAEMON,
    END_EFFECTOR,
    FIRMWARE_VERSION,
    IMPAIRMENT_KEYS,
    IMPAIRMENT_TABLES,
    LAB_HOST,
    LAB_PORT,
    LAB_TOKEN,
    LOG_LEVEL,
    PLANT,
    RATE_HZ,
    REPLY_DELAY_US,
    RT_PRIORITY,
    SEED,
    TOP_KEYS,
    UDP_ENDPOINT,
    WATCHDOG,
    TomlFile,
    dotted,
    firmware_for,
    ipv4,
)

TOKEN_ENV = "INERVE_LAB_TOKEN"
"""Environment variable read when `--lab-token` is not given (keeps the token out of `ps`)."""


@dataclass(frozen=True)
class ArmConfig:
    ip: str = ARM_IP.default
    plant: str = PLANT.default
    payload_kg: float = PAYLOAD_KG.default
    """0 by default, as the vendor ships the arm: an experiment that needs a payload sets it."""
    end_effector: str = END_EFFECTOR.default
    uplink: ImpairmentSpec = ImpairmentSpec()
    downlink: ImpairmentSpec = ImpairmentSpec()


@dataclass(frozen=True)
class DaemonConfig:
    arms: tuple[ArmConfig, ...] = (ArmConfig(),)
    clock: str = CLOCK.default
    rate_hz: float = RATE_HZ.default
    firmware: FirmwareVersion = FirmwareVersion(1, 11, 1)
    lab_host: str = LAB_HOST.default
    lab_port: int = LAB_PORT.default
    lab_token: str | None = None
    lab_enabled: bool = True
    """False: only the controller's own ports, as on hardware (`--no-lab`)."""
    seed: int = SEED.default
    watchdog: str = WATCHDOG.default
    watchdog_ms: float = WATCHDOG_MS.default
    log_level: str = LOG_LEVEL.default
    log_format: str | None = None
    udp_endpoint: str = UDP_ENDPOINT.default
    """"source": adopt the first datagram from the TCP peer's host, whatever its port says."""
    reply_delay_us: float = REPLY_DELAY_US.default
    """The floor of the controller's answer time (realtime clock only)."""
    rt_priority: int = RT_PRIORITY.default
    """1-99: the loop runs under SCHED_FIFO at this priority; 0: the normal scheduler; -1 (the
    default): SCHED_FIFO 20 where the process may have it."""
    tcp_port: int = 50001
    udp_port: int = 50000


DIRECTION_PREFIXES = {"": "both directions", "uplink-": "uplink", "downlink-": "downlink"}
"""Flag prefixes: none means both directions; a named direction wins over the unprefixed flag."""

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

Every value is checked before anything starts: a bad one ends the program with one line
naming the setting (in TOML: file, line and key), the value and what is allowed, exit 2.

TOML (--config): top-level keys are the long flags with underscores (clock, rate_hz, seed,
plant, payload_kg, watchdog, watchdog_ms, lab_host, lab_port, lab_token, firmware_version,
arm_ip, ...); impairments in [impairment.both], [impairment.uplink], [impairment.downlink]
with the lab's keys (latency_ms, older name delay_ms; jitter_ms, distribution, correlation_pct,
loss_pct, loss_model = "random"|"gilbert_elliott", ge_p_pct, ge_r_pct, ge_loss_bad_pct,
ge_loss_good_pct, duplicate_pct, reorder); one [[arm]] table per arm (ip, plant, payload_kg,
end_effector, and [arm.impairment.uplink] ...). Example:

  clock = "virtual"
  seed = 7
  [impairment.uplink]
  latency_ms = 40
  jitter_ms = 5
  [[arm]]
  ip = "127.0.0.2"
  [[arm]]
  ip = "127.0.0.3"
  plant = "double-integrator"
  [arm.impairment.both]
  loss_pct = 2
"""


def add_impairment_flags(
    p: argparse.ArgumentParser | argparse._ArgumentGroup, prefix: str = "", what: str = ""
) -> None:
    """The netem-vocabulary flags of one direction (`prefix` "uplink-"…), shared with the lab
    CLI's `set-impairment`. Every flag defaults to None so only what was given is applied; the
    destinations are `ImpairmentSpec`'s fields (`delay_ms` for `--latency-ms`)."""
    d = prefix.replace("-", "_")
    suffix = f", {what}" if what else ""
    for attr in ("delay_ms", "jitter_ms", "correlation_pct", "loss_pct", "duplicate_pct"):
        s = IMPAIRMENT[attr]
        flags = [f"--{prefix}{name.replace('_', '-')}" for name in s.names]
        metavar = "MS" if s.unit == "ms" else "PCT"
        text = f"{s.help}{suffix}: {s.allowed()}".replace("%", "%%")
        s.add_to(p, *flags, dest=f"{d}{attr}", metavar=metavar, help=text)
    p.add_argument(
        f"--{prefix}jitter-distribution",
        f"--{prefix}distribution",
        dest=f"{d}distribution",
        choices=IMPAIRMENT["distribution"].choices,
        help=f"jitter distribution (default uniform){suffix}",
    )
    p.add_argument(
        f"--{prefix}loss-gemodel",
        dest=f"{d}loss_gemodel",
        type=IMPAIRMENT["ge_p_pct"].argtype(),
        nargs="+",
        metavar="PCT",
        help=f"Gilbert-Elliott burst loss: P [R [1-H [1-K]]]{suffix}",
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
    """The `ImpairmentSpec` fields the flags of `prefix` set (nothing for flags not given)."""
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
        raise ConfigError(f"--{prefix}loss-pct and --{prefix}loss-gemodel: choose one loss model")
    if loss is not None:
        out.update(loss_model="random", loss_pct=loss)
    if gemodel is not None:
        if not 1 <= len(gemodel) <= 4:
            raise ConfigError(
                f"--{prefix}loss-gemodel: P [R [1-H [1-K]]], got {len(gemodel)} values",
                setting=f"{d}loss_gemodel",
                value=gemodel,
                allowed="1 to 4 percentages",
            )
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
    p = Parser(
        prog="inerve-emulator",
        description="Emulate WidowX AI iNerve arm controllers (TCP 50001, UDP 50000).",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--config", type=Path, help="TOML file; flags given on the command line win")
    p.add_argument(
        "--arm-ip",
        action="append",
        type=_argtype(ipv4),
        help="serve an arm on this IPv4 address (repeatable: one plant, firmware, impairment "
        "and counters per address; the driver's ports are fixed, so each arm needs its own)",
    )
    PLANT.add_to(p, help="physics behind the controller (default wxai)")
    PAYLOAD_KG.add_to(p)
    END_EFFECTOR.add_to(p, help="boot end effector (default wxai_v0_follower)")
    CLOCK.add_to(
        p, help="realtime (timerfd, default) or virtual (time moves only on the lab's advance)"
    )
    RATE_HZ.add_to(p)
    FIRMWARE_VERSION.add_to(
        p, type=_argtype(firmware_for), help="1.9, 1.10 or 1.11 (default 1.11.1)"
    )
    LAB_HOST.add_to(p)
    p.add_argument(
        "--no-lab",
        dest="lab_enabled",
        action="store_false",
        default=None,
        help="serve only the controller's ports (TCP 50001, UDP 50000), as a real arm does",
    )
    LAB_PORT.add_to(p)
    LAB_TOKEN.add_to(p, help=f"token every lab request must carry (default: ${TOKEN_ENV})")
    SEED.add_to(p)
    WATCHDOG.add_to(
        p,
        help="what the firmware does after --watchdog-ms without real-time inputs. Default "
        "hold, like the vendor's firmware 1.11: it watches only the TCP connection and keeps "
        "applying the last input while TCP is up (losing TCP always idles the joints). idle: "
        "every joint idles; error: latch an error state (the joints idle until cleared)",
    )
    WATCHDOG_MS.add_to(p)
    UDP_ENDPOINT.add_to(
        p,
        help="where the real-time replies go. handshake (default, as the controller does): "
        "the address and port the driver's handshake names. source: the first datagram that "
        "comes from the TCP peer's host after a handshake names the endpoint, for a driver "
        "behind NAT (Docker's published ports rewrite the datagrams' source)",
    )
    REPLY_DELAY_US.add_to(p)
    RT_PRIORITY.add_to(p)
    LOG_LEVEL.add_to(p)
    p.add_argument(
        "--log-format",
        choices=("text", "json"),
        help="text: one readable line per event; json: JSON lines (default: json unless "
        "stderr is a terminal)",
    )
    impairment = p.add_argument_group("impairment (see below)")
    for prefix, what in DIRECTION_PREFIXES.items():
        add_impairment_flags(impairment, prefix, what)
    return p


def _argtype(convert: Any) -> Any:
    """An argparse `type=` of a converter that raises `ConfigError`."""

    def argtype(text: str) -> Any:
        try:
            return convert(text)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(f"{text!r}: expected {exc.allowed}") from None

    return argtype


def load(argv: list[str] | None = None) -> DaemonConfig:
    """The configuration of `argv` (and its `--config` file), or `ConfigError`."""
    args = parser().parse_args(argv)
    toml = TomlFile(args.config) if args.config is not None else None
    return merge(args, toml)


def is_loopback_host(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a name that might resolve anywhere


def _looks_numeric(host: str) -> bool:
    """Digits and dots only: meant as an IPv4 address, since no host name's last label is
    all digits (RFC 1123), so `127.0.0.300` is a typo to refuse, not a name to look up."""
    return all(label.isdigit() for label in host.split("."))


def _unknown(known: Any) -> str:
    return f"unknown key; known: {', '.join(sorted(known))}"


def _impairment_layers(toml: TomlFile, *path: str | int) -> tuple[dict[str, Any], dict[str, Any]]:
    """The (uplink, downlink) `ImpairmentSpec` fields of the `impairment` table at `path`."""
    table: Any = toml.table
    for part in path:
        table = table[part]
    if not isinstance(table, dict) or set(table) - set(IMPAIRMENT_TABLES):
        raise toml.refuse(f"expected tables named {', '.join(IMPAIRMENT_TABLES)}", *path)
    layers: dict[str, dict[str, Any]] = {}
    for name, sub in table.items():
        if not isinstance(sub, dict):
            raise toml.refuse("expected a table", *path, name)
        if unknown := sorted(set(sub) - set(IMPAIRMENT_KEYS)):
            raise toml.refuse(_unknown(IMPAIRMENT_KEYS), *path, name, unknown[0])
        layer: dict[str, Any] = {}
        for key in sub:
            attr = IMPAIRMENT_KEYS[key]
            if attr in layer:
                raise toml.refuse("and its older name both given: give it once", *path, name, key)
            layer[attr] = toml.check(IMPAIRMENT[attr], *path, name, key)
        layers[name] = layer
    both = layers.get("both", {})
    return {**both, **layers.get("uplink", {})}, {**both, **layers.get("downlink", {})}


def _spec(*layers: dict[str, Any], what: str) -> ImpairmentSpec:
    merged: dict[str, Any] = {}
    for layer in layers:
        merged.update(layer)
    try:
        return ImpairmentSpec.from_dict(merged)
    except ProtocolError as exc:  # every value was checked; a combination could still fail
        raise ConfigError(f"{what}: {exc}") from None


def merge(args: argparse.Namespace, toml: TomlFile | None = None) -> DaemonConfig:
    """TOML first, then flags. `[[arm]]` tables describe arms; top-level keys are defaults."""
    table = toml.table if toml is not None else {}
    if toml is not None and (unknown := sorted(set(table) - TOP_KEYS)):
        raise toml.refuse(_unknown(TOP_KEYS), unknown[0])
    updates: dict[str, Any] = {}
    top: dict[str, Any] = {}
    for key in table:
        if toml is not None and key in DAEMON:
            updates[key] = toml.check(DAEMON[key], key)
        elif toml is not None and key in ARM:
            top[key] = toml.check(ARM[key], key)
    for key in DAEMON:
        value = getattr(args, key, None)
        if value is not None:
            updates[key] = value
    if "lab_token" not in updates and os.environ.get(TOKEN_ENV):
        updates["lab_token"] = os.environ[TOKEN_ENV]
    if toml is not None and "firmware_version" in table:
        text = toml.check(FIRMWARE_VERSION, "firmware_version")
        try:
            updates["firmware"] = firmware_for(text)
        except ConfigError as exc:
            raise exc.at(toml.where("firmware_version")) from None
    if args.firmware_version is not None:
        updates["firmware"] = args.firmware_version
    updates["log_format"] = getattr(args, "log_format", None)
    cfg = replace(DaemonConfig(), **updates)

    toml_up: dict[str, Any] = {}
    toml_down: dict[str, Any] = {}
    if toml is not None and "impairment" in table:
        toml_up, toml_down = _impairment_layers(toml, "impairment")
    both = impairment_updates(args)
    flags_up = {**both, **impairment_updates(args, "uplink-")}
    flags_down = {**both, **impairment_updates(args, "downlink-")}
    flags = {k: getattr(args, k) for k in ARM if getattr(args, k) is not None}

    arms = [
        ArmConfig(
            ip=entry.ip,
            **{**top, **entry.keys, **flags},  # command-line flags win over the TOML's keys
            uplink=_spec(toml_up, entry.uplink, flags_up, what=f"{entry.ip} uplink"),
            downlink=_spec(toml_down, entry.downlink, flags_down, what=f"{entry.ip} downlink"),
        )
        for entry in _arm_entries(args, toml)
    ]
    if len({a.ip for a in arms}) != len(arms):
        raise ConfigError("each arm needs its own address (the driver cannot choose ports)")
    if _looks_numeric(cfg.lab_host):
        ipv4(cfg.lab_host, "--lab-host")
    if not is_loopback_host(cfg.lab_host) and not cfg.lab_token:
        raise ConfigError(
            f"--lab-host {cfg.lab_host}: a lab reachable off this host needs --lab-token"
        )
    return replace(cfg, arms=tuple(arms))


@dataclass(frozen=True)
class _ArmEntry:
    """One arm as the TOML (or a flag) describes it, every value checked."""

    ip: str
    keys: dict[str, Any] = field(default_factory=dict)
    uplink: dict[str, Any] = field(default_factory=dict)
    downlink: dict[str, Any] = field(default_factory=dict)


def _arm_entries(args: argparse.Namespace, toml: TomlFile | None) -> list[_ArmEntry]:
    """The arms: the flags' addresses, else the TOML's `[[arm]]` tables, else its `arm_ip`
    (one address or a list), else the default. The TOML's arms are checked even when flags
    replace them: a mistake in a file is reported, not silently ignored."""
    from_toml = _toml_arms(toml) if toml is not None else []
    if args.arm_ip:
        return [_ArmEntry(ip) for ip in args.arm_ip]
    return from_toml or [_ArmEntry(ARM_IP.default)]


def _toml_arms(toml: TomlFile) -> list[_ArmEntry]:
    table = toml.table
    if "arm" not in table:
        ips = table.get("arm_ip", [])
        listed = [ips] if isinstance(ips, str) else ips
        if not isinstance(listed, list) or ("arm_ip" in table and not listed):
            raise toml.refuse(f"{ips!r}; expected an IPv4 address or a list of them", "arm_ip")
        try:
            return [_ArmEntry(ipv4(ip)) for ip in listed]
        except ConfigError as exc:
            raise exc.at(toml.where("arm_ip")) from None
    arms = table["arm"]
    if not isinstance(arms, list) or not arms:
        raise toml.refuse("expected one or more [[arm]] tables", "arm")
    out = []
    known = {*ARM, "ip", "impairment"}
    for n, entry in enumerate(arms):
        if not isinstance(entry, dict):
            raise toml.refuse("expected a table", "arm", n)
        if unknown := sorted(set(entry) - known):
            raise toml.refuse(_unknown(known), "arm", n, unknown[0])
        try:
            ip = ipv4(entry.get("ip", ARM_IP.default), dotted(("arm", n, "ip")))
        except ConfigError as exc:
            raise exc.at(toml.where("arm", n, "ip")) from None
        keys = {k: toml.check(ARM[k], "arm", n, k) for k in entry if k in ARM}
        up: dict[str, Any] = {}
        down: dict[str, Any] = {}
        if "impairment" in entry:
            up, down = _impairment_layers(toml, "arm", n, "impairment")
        out.append(_ArmEntry(ip, keys, up, down))
    return out
