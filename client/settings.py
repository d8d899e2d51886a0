"""The experiments' parameters, declared once: name, type, unit, range, default, help.

`declare(parser)` gives each declared flag of `python -m client`'s parser its declaration's
argparse `type=`, so a bad value is refused while the command line is parsed: one line
naming the flag, the value and what is allowed, before any connection is made. The ranges
are what the lesson's analysis can work with (Bryson's rule divides by each tolerance; a
zero or non-finite R has no LQR gain; the step stays within joint 0's range).
"""

from __future__ import annotations

import argparse

from protocol.description import standard_wxai_v0
from protocol.lab import LAB_PORT as DEFAULT_LAB_PORT
from protocol.settings import EXIT_USAGE, ConfigError, Parser, Setting

from .experiments.lesson import LESSON_TOLERANCES

__all__ = ["EXIT_USAGE", "ConfigError", "Parser", "declare"]

_JOINT0 = standard_wxai_v0().joint_limits[0]  # the joint the lesson's experiments step

RATE_HZ = Setting(
    "rate_hz",
    float,
    100.0,
    "host loop rate",
    "Hz",
    1.0,
    1000.0,  # a 1 ms period: beyond it a host's timer and the socket decide, not the loop
)
LAB_PORT = Setting("lab_port", int, DEFAULT_LAB_PORT, "the emulator's lab port", "", 1, 65535)
R = Setting(
    "R",
    float,
    None,
    "LQR command weight (Bryson: 1/u_max^2)",
    "",
    0.0,
    100.0,  # u_max = 0.1 rad/s^2: a slower loop never settles within a run
    lo_open=True,
)
Q_TOL = Setting(
    "q_tol", float, LESSON_TOLERANCES[0], "position tolerance", "rad", 1e-6, _JOINT0.position_max
)
V_TOL = Setting("v_tol", float, LESSON_TOLERANCES[1], "velocity tolerance", "rad/s", 1e-6, 100.0)
U_TOL = Setting("u_tol", float, LESSON_TOLERANCES[2], "command tolerance", "rad/s²", 1e-6, 1e4)
STEP = Setting(
    "step",
    float,
    0.05,
    "position step of joint 0 from rest",
    "rad",
    0.0,
    _JOINT0.position_max,
    lo_open=True,  # a zero step has no settling time (1 % of nothing)
)
SWEEP_STEP = Setting(
    "step",
    float,
    None,
    "position step from rest (default 0.05; with --arm-joint, one the gentlest gain's first "
    "torque can move through the joint's stiction)",
    "rad",
    0.0,
    _JOINT0.position_max,
    lo_open=True,
)
DELAY_MS = Setting(
    "delay_ms",
    float,
    80.0,
    "uplink delay, rounded to whole host ticks (the table shows both)",
    "ms",
    0.0,
    10_000.0,
)
SETTLE_MAX_S = Setting(
    "settle_max_s",
    float,
    None,
    "check: each step settles (1 %) within this (default: within the 3 s run)",
    "s",
    0.0,
    3600.0,
    lo_open=True,
)
SETTLE_TOL_S = Setting(
    "settle_tol_s",
    float,
    0.02,
    "check: each step settles within this of the linear model's settling time (double "
    "integrator only)",
    "s",
    0.0,
    3600.0,
)
SECONDS = Setting("seconds", float, 10.0, "probe duration", "s", 0.0, 3600.0, lo_open=True)
RESOLUTION_MS = Setting(
    "resolution_ms", float, 1.0, "virtual clock: the step replies are timed with", "ms", 0.01, 100.0
)

COMMON = {s.name: s for s in (RATE_HZ, LAB_PORT)}
"""Options every experiment shares (the arm experiments too)."""
EXPERIMENTS: dict[str, dict[str, Setting]] = {
    "sweep": {s.name: s for s in (R, Q_TOL, V_TOL, SWEEP_STEP, SETTLE_MAX_S, SETTLE_TOL_S)},
    "augmented": {s.name: s for s in (DELAY_MS, Q_TOL, V_TOL, U_TOL, STEP)},
    "latency": {s.name: s for s in (SECONDS, RESOLUTION_MS)},
    "bryson": {s.name: s for s in (Q_TOL, V_TOL, U_TOL, STEP)},
}


def declare(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """`parser` with each declared flag's `type=` replaced by its declaration's check, and every
    flag's help saying its unit (from the declaration) and its default.

    The flags stay where `client.__main__` defines them; only their conversion changes, so
    an experiment added there without a declaration keeps argparse's own conversion. The
    shared options are checked in every sub-command, however deep (`arm track ...`).
    """
    _declare(parser, COMMON)
    return parser


def _declare(parser: argparse.ArgumentParser, settings: dict[str, Setting]) -> None:
    for action in parser._actions:
        setting = settings.get(action.dest)
        if setting is not None and action.type is not None:
            action.type = setting.argtype()
        if action.option_strings and action.help != argparse.SUPPRESS:
            action.help = _help(action, setting)
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                _declare(sub, {**COMMON, **EXPERIMENTS.get(name, {})})


def _help(action: argparse.Action, setting: Setting | None) -> str:
    """The flag's help, completed: a declared flag without one gets its declaration's (what it
    is and what it takes, unit included); every flag with a default says it."""
    text = action.help or ""
    if setting is not None:
        if not text:
            text = f"{setting.help}: {setting.allowed()}".replace("%", "%%")
        elif setting.unit and setting.unit not in text:
            text = f"{text}, {setting.unit}"
    default = action.default
    if default in (None, False, argparse.SUPPRESS) or "default" in text:
        return text
    if isinstance(default, list | tuple):
        shown = " ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in default)
    else:
        shown = f"{default:g}" if isinstance(default, float) else str(default)
    return f"{text} (default {shown})"
