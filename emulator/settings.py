"""The daemon's settings, declared once for its command line, its TOML file and the lab.

Each is a `protocol.settings.Setting`: its TOML key is its name, its flag the name with dashes
(`rate_hz`, `--rate-hz`). The impairment, payload and watchdog settings are the lab's own
declarations, so a value the lab refuses is refused on the command line and in TOML too.
`TomlFile` reads a `--config` file and says on which line a key stands: tomllib reports lines
only for syntax errors, and a refused value must name its file, line and key.
"""

from __future__ import annotations

import ipaddress
import re
from pathlib import Path
from typing import Any

from protocol.compat import tomllib
from protocol.description import end_effector_names
from protocol.lab import LAB_PORT as DEFAULT_LAB_PORT
from protocol.settings import (
    IMPAIRMENT,
    PAYLOAD_KG,
    WATCHDOG_ACTIONS,
    WATCHDOG_MS,
    ConfigError,
    Setting,
)
from protocol.wire import FirmwareVersion

PLANTS = ("wxai", "double-integrator")

CLOCK = Setting(
    "clock",
    str,
    "realtime",
    "realtime (timerfd) or virtual (time moves only on the lab's advance)",
    choices=("realtime", "virtual"),
)
RATE_HZ = Setting(
    "rate_hz",
    float,
    500.0,
    "firmware loop rate",
    "Hz",
    1.0,
    5000.0,  # ten times the vendor's 500 Hz loop: beyond it a tick costs more than its period
)
FIRMWARE_VERSION = Setting(
    "firmware_version", str, "1.11.1", "firmware spoken: 1.9, 1.10 or 1.11 (x.y: the newest)"
)
LAB_HOST = Setting(
    "lab_host",
    str,
    "127.0.0.1",
    "lab control plane address (any non-loopback address needs --lab-token)",
)
LAB_PORT = Setting(
    "lab_port",
    int,
    DEFAULT_LAB_PORT,
    "lab control plane TCP port (0: the system picks a free one)",
    "",
    0,
    65535,
)
LAB_TOKEN = Setting("lab_token", str, None, "token every lab request must carry")
LAB_ENABLED = Setting("lab_enabled", bool, True, "serve the lab control plane (--no-lab: not)")
SEED = Setting("seed", int, 0, "seed of every random stream", "", 0, 2**32 - 1)
WATCHDOG = Setting(
    "watchdog",
    str,
    "hold",
    "what the firmware does after --watchdog-ms without real-time inputs",
    choices=WATCHDOG_ACTIONS,
)
LOG_LEVEL = Setting(
    "log_level", str, "info", "log level", choices=("debug", "info", "warning", "error")
)
PLANT = Setting("plant", str, "wxai", "physics behind the controller", choices=PLANTS)
END_EFFECTOR = Setting(
    "end_effector", str, "wxai_v0_follower", "boot end effector", choices=end_effector_names()
)
ARM_IP = Setting("arm_ip", str, "127.0.0.1", "an emulated arm's IPv4 address")
UDP_ENDPOINT = Setting(
    "udp_endpoint",
    str,
    "handshake",
    "where the real-time replies go: the endpoint the driver's handshake names, or the source "
    "of its first datagram from the TCP peer's host (for a driver behind NAT)",
    choices=("handshake", "source"),
)
REPLY_DELAY_US = Setting(
    "reply_delay_us",
    float,
    50.0,
    "how long the controller takes at least to answer a real-time datagram (realtime clock "
    "only; 0: at once). The vendor's driver empties its socket after each send and before it "
    "waits, so a reply that beats that step is thrown away and costs it a receive timeout",
    "µs",
    0.0,
    900.0,  # the vendor driver waits 1 ms for a reply: beyond that every reply would be late
)
"""A real controller never answers within microseconds: the datagrams cross Ethernet and wait
for the firmware's next poll of its socket. The vendor driver relies on it without saying so:
after sending it switches its socket to non-blocking, reads it empty, and only then waits.
Measured on a 2-vCPU VM with one vendor driver spinning 3 s against the emulator (its lost
replies counted in the kernel): answering at once lost 128 of 14 857 under the normal
scheduler and 365 of 414 with the loop under SCHED_FIFO, where the loop preempts the driver
the moment its datagram lands. With the datagram held 50 µs, 2–7 of some 14 000 under
SCHED_FIFO (the loop sleeps meanwhile and the driver empties its socket), none under the
normal scheduler. The floor makes every round trip at least 50 µs longer, and costs the loop a
second wake-up per datagram; `--reply-delay-us 0` restores answering at once."""

RT_AUTO = -1
RT_AUTO_PRIORITY = 20
RT_PRIORITY = Setting(
    "rt_priority",
    int,
    RT_AUTO,
    f"SCHED_FIFO priority of the firmware's loop: {RT_AUTO} (the default) takes "
    f"{RT_AUTO_PRIORITY} where this process may (root, CAP_SYS_NICE or an RLIMIT_RTPRIO), else "
    "keeps the normal scheduler and says so once; 1-99 that priority; 0 the normal scheduler",
    "",
    RT_AUTO,
    99,
)
"""A controller's firmware has a processor of its own; on a host shared with busy drivers (the
vendor's teleoperation pattern spins a core per driver) the nearest thing is a real-time
priority, which the daemon takes by default where it may. Under it the loop preempts a driver
the moment the driver's datagram lands, which is why `REPLY_DELAY_US` exists. Refused for
`RT_AUTO`, it says so once at info and runs under the normal scheduler; a priority asked for by
number and refused is a warning."""

DAEMON: dict[str, Setting] = {
    s.name: s
    for s in (
        CLOCK,
        RATE_HZ,
        LAB_HOST,
        LAB_PORT,
        LAB_TOKEN,
        LAB_ENABLED,
        SEED,
        WATCHDOG,
        WATCHDOG_MS,
        LOG_LEVEL,
        UDP_ENDPOINT,
        REPLY_DELAY_US,
        RT_PRIORITY,
    )
}
"""Top-level TOML keys that are `DaemonConfig` fields of the same name."""
ARM: dict[str, Setting] = {s.name: s for s in (PLANT, PAYLOAD_KG, END_EFFECTOR)}
"""Keys an `[[arm]]` table may hold (besides `ip` and `impairment`), also allowed at the top
level as every arm's default."""
TOP_KEYS = {*DAEMON, *ARM, FIRMWARE_VERSION.name, ARM_IP.name, "arm", "impairment"}
IMPAIRMENT_TABLES = ("both", "uplink", "downlink")
IMPAIRMENT_KEYS = {name: field for field, s in IMPAIRMENT.items() for name in s.names}
"""A TOML impairment key (a setting's name or an older alias) -> the `ImpairmentSpec` field."""

_LINES = {9: 4, 10: 0, 11: 1}
"""The newest firmware of each line the emulator knows: '1.10' means 1.10.0."""


def firmware_for(text: str) -> FirmwareVersion:
    """'1.10' means the newest firmware of that line the emulator knows (x.y.1 for 1.11)."""
    allowed = "1.9, 1.10 or 1.11 (or a full version of those lines, e.g. 1.11.1)"
    refused = ConfigError(
        f"firmware_version: {text!r}; expected {allowed}",
        setting="firmware_version",
        value=text,
        allowed=allowed,
    )
    try:
        version = FirmwareVersion.parse(text)
    except ValueError:
        raise refused from None
    if version.major != 1 or version.minor not in _LINES:
        raise refused
    if text.count(".") == 1:
        version = FirmwareVersion(1, version.minor, _LINES[version.minor])
    return version


def ipv4(text: Any, key: str = "arm_ip") -> str:
    """An arm's address: the driver speaks IPv4 only."""
    allowed = "an IPv4 address, e.g. 127.0.0.2"
    try:
        return str(ipaddress.IPv4Address(text if isinstance(text, str) else None))
    except ValueError:
        raise ConfigError(
            f"{key}: {text!r}; expected {allowed}", setting=key, value=text, allowed=allowed
        ) from None


# --- TOML files: values and the lines they stand on ---------------------------------------------

_BARE = r"[A-Za-z0-9_-]+|\"[^\"]*\"|'[^']*'"
_DOTTED = rf"(?:{_BARE})(?:\s*\.\s*(?:{_BARE}))*"
_HEADER = re.compile(rf"^\s*(\[\[|\[)\s*({_DOTTED})\s*\]\]?\s*(?:#.*)?$")
_KEY = re.compile(rf"^\s*({_DOTTED})\s*=")
_PART = re.compile(_BARE)


def _parts(dotted: str) -> tuple[str, ...]:
    return tuple(p.strip("\"'") for p in _PART.findall(dotted))


def dotted(path: tuple[str | int, ...]) -> str:
    """("arm", 1, "impairment", "uplink") -> "arm[1].impairment.uplink"."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out


class TomlFile:
    """A TOML file's table, and the line of each key in it.

    The line index is a light scan of the text: table headers (`[a.b]`, `[[arm]]`, counting
    array entries) and `key =` lines, skipping multi-line strings. tomllib has already
    accepted the file when it runs, so the scan never has to judge syntax; a key it cannot
    place is reported at its table's line, or without a line.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            text = path.read_text()
            self.table: dict[str, Any] = tomllib.loads(text)
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ConfigError(f"--config {path}: {exc}") from None
        self.lines = self._index(text)

    @staticmethod
    def _index(text: str) -> dict[tuple[str | int, ...], int]:
        lines: dict[tuple[str | int, ...], int] = {}
        arrays: dict[tuple[str | int, ...], int] = {}  # array-of-tables path -> last index
        table: tuple[str | int, ...] = ()
        multiline: str | None = None

        def resolve(parts: tuple[str, ...]) -> tuple[str | int, ...]:
            out: tuple[str | int, ...] = ()
            for part in parts:
                out = (*out, part)
                if out in arrays:
                    out = (*out, arrays[out])  # `[arm.impairment]` belongs to the last [[arm]]
            return out

        for number, line in enumerate(text.splitlines(), 1):
            if multiline is not None:
                if multiline in line:
                    multiline = None
                continue
            if header := _HEADER.match(line):
                parts = _parts(header[2])
                if header[1] == "[[":
                    array = (*resolve(parts[:-1]), parts[-1])
                    arrays[array] = arrays.get(array, -1) + 1
                    table = (*array, arrays[array])
                else:
                    table = resolve(parts)
                lines.setdefault(table, number)
            elif key := _KEY.match(line):
                lines.setdefault((*table, *_parts(key[1])), number)
                rest = line[key.end() :]
                for quotes in ('"""', "'''"):
                    if rest.count(quotes) == 1:
                        multiline = quotes
        return lines

    def where(self, *path: str | int) -> str:
        """`file:line` of a key (or table) path: its own line, else its nearest table's."""
        for end in range(len(path), 0, -1):
            if (line := self.lines.get(path[:end])) is not None:
                return f"{self.path}:{line}"
        return str(self.path)

    def check(self, setting: Setting, *path: str | int) -> Any:
        """The value at `path` checked by `setting`; a refusal names file, line and key."""
        value: Any = self.table
        for part in path:
            value = value[part]
        try:
            return setting.check(value, dotted(path))
        except ConfigError as exc:
            raise exc.at(self.where(*path)) from None

    def refuse(self, message: str, *path: str | int) -> ConfigError:
        """An error about the key or table at `path` ("file:line: arm[1]: message")."""
        return ConfigError(f"{dotted(path)}: {message}" if path else message).at(self.where(*path))
