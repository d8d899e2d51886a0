"""Settings a person types: one declaration each, checked the same way wherever it is given.

A `Setting` holds a setting's name, type, unit, allowed range or choices, default and help.
The emulator's command line and TOML file, the lab's requests and the client's experiment flags
all check values through it, so a setting has one range and one way of saying what is allowed.
Values that are not finite are refused everywhere: a NaN compares false with every bound, so
an unchecked one slips through a range test and surfaces later as a crash or a garbage figure.

A bad value raises `ConfigError`; only a program's `__main__` turns it into a message and an
exit status. `Parser` is an `argparse.ArgumentParser` whose usage errors raise it too, so a
mistyped flag gives one line (not argparse's usage block) and the caller decides the exit.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NoReturn

EXIT_USAGE = 2
"""Exit status of a program refusing its settings (argparse's own for usage errors)."""


class ConfigError(ValueError):
    """A setting given a value it cannot take, or settings that cannot go together.

    `setting`, `value` and `allowed` say what was refused (None for a combination); `source`,
    when known, says where the value came from ("arms.toml:7: impairment.uplink.loss_pct").
    `str()` is one line.
    """

    def __init__(
        self,
        message: str,
        *,
        setting: str | None = None,
        value: Any = None,
        allowed: str | None = None,
        source: str | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.setting = setting
        self.value = value
        self.allowed = allowed
        self.source = source

    def at(self, source: str) -> ConfigError:
        """The same error, said to come from `source` (a file, line and key)."""
        return ConfigError(
            self.message,
            setting=self.setting,
            value=self.value,
            allowed=self.allowed,
            source=source,
        )

    def __str__(self) -> str:
        text = " ".join(self.message.split())  # one line, whatever the message held
        return f"{self.source}: {text}" if self.source else text


def _bound(x: float) -> str:
    """A range end as a person writes it: 3600000, not 3.6e+06; 0.1, not 0.1000000000000000055."""
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return f"{x:g}" if isinstance(x, float) else str(x)


@dataclass(frozen=True)
class Setting:
    """One setting: `name` is its TOML and lab key, and its flag with dashes (`--rate-hz`).

    `kind` is float, int, str or bool. Numbers lie within [`lo`, `hi`] (`lo_open`: strictly
    above `lo`, for quantities that must be positive). A str setting with `choices` takes one
    of them. `aliases` are older names still accepted (never documented as the name).
    """

    name: str
    kind: type
    default: Any
    help: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple[str, ...] = ()
    aliases: tuple[str, ...] = ()

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")

    @property
    def names(self) -> tuple[str, ...]:
        return (self.name, *self.aliases)

    def allowed(self) -> str:
        """What the setting takes, in words: "a number within [1, 5000] Hz"."""
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if self.kind is bool:
            return "true or false"
        if self.kind is str:
            return "text"
        what = "an integer" if self.kind is int else "a finite number"
        unit = f" {self.unit}" if self.unit else ""
        if self.lo is not None and self.hi is not None:
            left = "(" if self.lo_open else "["
            return f"{what} within {left}{_bound(self.lo)}, {_bound(self.hi)}]{unit}"
        if self.lo is not None:
            return f"{what} {'>' if self.lo_open else '>='} {_bound(self.lo)}{unit}"
        return what + unit

    def refuse(self, value: Any, key: str | None = None) -> NoReturn:
        key = key or self.name
        raise ConfigError(
            f"{key}: {value!r}; expected {self.allowed()}",
            setting=key,
            value=value,
            allowed=self.allowed(),
        )

    def in_range(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        if self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo):
            return False
        return self.hi is None or value <= self.hi

    def check(self, value: Any, key: str | None = None) -> Any:
        """A typed value (from TOML or msgpack) as the setting's kind, or `ConfigError`.

        An int is a float here (TOML's `delay_ms = 5`); a bool is never a number, and a float
        is never an int (a seed of 1.5 is a typo, not a seed).
        """
        if self.choices:
            if not isinstance(value, str) or value not in self.choices:
                self.refuse(value, key)
            return value
        if self.kind is bool or self.kind is str:
            if not isinstance(value, self.kind):
                self.refuse(value, key)
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.refuse(value, key)
        if self.kind is int and not isinstance(value, int):
            self.refuse(value, key)
        if not self.in_range(value):
            self.refuse(value, key)
        return int(value) if self.kind is int else float(value)

    def parse(self, text: str, key: str | None = None) -> Any:
        """A command-line word as the setting's kind, or `ConfigError`."""
        if self.kind is float:
            try:
                value: Any = float(text)
            except ValueError:
                self.refuse(text, key)
            return self.check(value, key)
        if self.kind is int:
            try:
                value = int(text)
            except ValueError:
                self.refuse(text, key)
            return self.check(value, key)
        if self.kind is bool:
            words = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}
            if text.lower() not in words:
                self.refuse(text, key)
            return words[text.lower()]
        return self.check(text, key)

    def argtype(self) -> Callable[[str], Any]:
        """An argparse `type=`: argparse then says "argument --rate-hz: '0': expected ..."."""

        def convert(text: str) -> Any:
            try:
                return self.parse(text)
            except ConfigError as exc:
                raise argparse.ArgumentTypeError(f"{text!r}: expected {exc.allowed}") from None

        convert.__name__ = self.name  # argparse names the type in some messages
        return convert

    def add_to(self, parser: Any, *flags: str, **kwargs: Any) -> Any:
        """Add the setting's flag (and its aliases' flags) to an argparse parser or group.

        Its default stays None unless `default=` is given, so a caller can tell a flag given
        from one left out (a TOML value must not be overridden by a default).
        """
        names = flags or tuple("--" + n.replace("_", "-") for n in self.names)
        if not self.choices and self.kind is not bool:
            kwargs.setdefault("type", self.argtype())
        if self.choices:
            kwargs.setdefault("choices", self.choices)
        if self.unit.isalpha() and names[0].startswith("-"):
            # --rate-hz HZ, --reply-delay-us US (a metavar is typed: µ is written u)
            kwargs.setdefault("metavar", self.unit.replace("µ", "u").upper())
        allowed = "" if self.kind is str and not self.choices else f": {self.allowed()}"
        default = "" if self.default is None else f"; default {self.default}"
        kwargs.setdefault("help", f"{self.help}{allowed}{default}".replace("%", "%%"))
        if names[0].startswith("-"):
            kwargs.setdefault("dest", self.name)
        return parser.add_argument(*names, **kwargs)


_NEGATIVE = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.I)


class Parser(argparse.ArgumentParser):
    """argparse whose usage errors raise `ConfigError` (one line) instead of exiting.

    `--help` still prints and exits 0, as a person asking for help expects. A word such as
    `-1e3` or `-inf` after a flag is read as its (negative) value, so the refusal can name the
    value; argparse alone takes them for unknown flags ("expected one argument").
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE

    def error(self, message: str) -> NoReturn:
        raise ConfigError(message)


def percent(name: str, help: str, default: float = 0.0, **kw: Any) -> Setting:
    return Setting(name, float, default, help, "%", 0.0, 100.0, **kw)


# --- settings the lab shares with the emulator's command line and TOML --------------------------

LATENCY_MS = Setting(
    "latency_ms",
    float,
    0.0,
    "one-way delay (netem delay)",
    "ms",
    0.0,
    10_000.0,
    aliases=("delay_ms",),
)
JITTER_MS = Setting("jitter_ms", float, 0.0, "jitter around the delay", "ms", 0.0, 10_000.0)
DISTRIBUTIONS = ("uniform", "normal", "pareto", "paretonormal")
LOSS_MODELS = ("random", "gilbert_elliott")
IMPAIRMENT: dict[str, Setting] = {
    # Keyed by `ImpairmentSpec`'s field; the setting's name is what a person types.
    "delay_ms": LATENCY_MS,
    "jitter_ms": JITTER_MS,
    "distribution": Setting(
        "distribution", str, "uniform", "jitter distribution", choices=DISTRIBUTIONS
    ),
    "correlation_pct": percent("correlation_pct", "jitter correlation with the previous draw"),
    "loss_pct": percent("loss_pct", "random (Bernoulli) loss"),
    "loss_model": Setting("loss_model", str, "random", "loss model", choices=LOSS_MODELS),
    "ge_p_pct": percent("ge_p_pct", "Gilbert-Elliott good->bad"),
    "ge_r_pct": percent("ge_r_pct", "Gilbert-Elliott bad->good", 100.0),
    "ge_loss_bad_pct": percent("ge_loss_bad_pct", "loss in the bad state (netem 1-h)", 100.0),
    "ge_loss_good_pct": percent("ge_loss_good_pct", "loss in the good state (netem 1-k)"),
    "duplicate_pct": percent("duplicate_pct", "duplication"),
    "reorder": Setting("reorder", bool, False, "let jitter reorder datagrams"),
}
"""One direction of a link, in tc-netem's vocabulary (see `protocol.lab.ImpairmentSpec`)."""

RATED_PAYLOAD_KG = 1.5
"""The WidowX AI's rated payload (Trossen Robotics' specification): every payload setting's
upper bound, the emulator's and the client's."""
PAYLOAD_KG = Setting(
    "payload_kg",
    float,
    0.0,
    "mass at the tool that the controller is not told of",
    "kg",
    0.0,
    RATED_PAYLOAD_KG,
)
WATCHDOG_MS = Setting(
    "watchdog_ms",
    float,
    100.0,
    "silence on the real-time inputs before the watchdog acts",
    "ms",
    1.0,
    3_600_000.0,
)
WATCHDOG_ACTIONS = ("hold", "idle", "error")
