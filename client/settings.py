"""The experiments' parameters, declared once: name, type, unit, range, default, help.

`declare(parser)` gives each declared flag of `python -m client`'s parser its declaration's
argparse `type=`, so a bad value is refused while the command line is parsed: one line
naming the flag, the value and what is allowed, before any connection is made. The ranges
are what the lesson's analysis can work with (Bryson's rule divides by each tolerance; a
zero or non-finite R has no LQR gain; the step stays within joint 0's range).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from protocol.description import standard_wxai_v0
from protocol.lab import LAB_PORT as DEFAULT_LAB_PORT
from protocol.settings import EXIT_USAGE, RATED_PAYLOAD_KG, ConfigError, Parser, Setting

from .experiments.lesson import LESSON_TOLERANCES
from .safety import DEFAULT_BAND_RAD, DEFAULT_VELOCITY_FRACTION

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
BAND_RAD = Setting(
    "band_rad",
    float,
    DEFAULT_BAND_RAD,
    "safety envelope: the error's band about the reference",
    "rad",
    0.0,
    math.pi,
    lo_open=True,  # a NaN or negative band would never trip: a real arm's safety net gone
)
VELOCITY_FRACTION = Setting(
    "velocity_fraction",
    float,
    DEFAULT_VELOCITY_FRACTION,
    "safety envelope: the fraction of the velocity limit a run may reach",
    "",
    0.0,
    1.0,
    lo_open=True,
)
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
    0.01,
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

# mpc
U_MAX = Setting("u_max", float, 8.0, "actuator effort limit", "rad/s²", 0.0, 1e4, lo_open=True)
HORIZON = Setting("horizon", int, 40, "MPC horizon N", "host ticks", 1, 1000)
MPC_DELAYS_MS = Setting(
    "delay_ms",
    float,
    None,
    "uplink delays of the delayed rows (whole host ticks)",
    "ms",
    0.0,
    10_000.0,
)
V_MAX = Setting("v_max", float, None, "MPC velocity bound", "rad/s", 0.0, 100.0, lo_open=True)
ARM_JOINT = Setting("arm_joint", int, None, "the arm joint the sweep drives", "", 0, 5)
"""0..5: the arm's six joints (the gripper is not a lesson's plant)."""
SWEEP_PAYLOAD_KG = Setting(
    "payload_kg", float, 0.0, "--arm-joint: the payload fitted (M_jj)", "kg", 0.0, RATED_PAYLOAD_KG
)

# arm (the coupled arm's experiments: `arm hover|track|payload|delay|mpc`)
PAYLOAD_KG = Setting(
    "payload_kg",
    float,
    None,
    "the payload the client is told (emulator: 0.2, the lesson's 200 g, which the lab fits; "
    "a real arm: required, what its gripper holds)",
    "kg",
    0.0,
    RATED_PAYLOAD_KG,
)
PLANT_PAYLOAD_KG = Setting(
    "plant_payload_kg",
    float,
    None,
    "the payload the lab sets (default: as told)",
    "kg",
    0.0,
    RATED_PAYLOAD_KG,
)
PAYLOAD_AFTER_KG = Setting(
    "payload_after_kg",
    float,
    0.5,
    "the plant's payload after the change",
    "kg",
    0.0,
    RATED_PAYLOAD_KG,
)
ARM_Q_TOL = Setting("q_tol", float, 0.05, "Bryson position tolerance", "rad", 1e-6, math.pi)
ARM_V_TOL = Setting("v_tol", float, 1.0, "Bryson velocity tolerance", "rad/s", 1e-6, 100.0)
A_TOL = Setting("a_tol", float, 8.0, "Bryson acceleration budget (× M_jj)", "rad/s²", 1e-6, 1e4)
MOVE_S = Setting("move_s", float, 2.0, "the quintic move's duration", "s", 0.0, 60.0, lo_open=True)
MAX_DELAY_MS = Setting("max_delay_ms", float, 60.0, "the largest delay tried", "ms", 0.0, 10_000.0)
DELAY_STEP_MS = Setting(
    "delay_step_ms", float, 10.0, "the delay's increment", "ms", 0.0, 10_000.0, lo_open=True
)

_SWEEP = (R, Q_TOL, V_TOL, SWEEP_STEP, SETTLE_MAX_S, SETTLE_TOL_S, ARM_JOINT, SWEEP_PAYLOAD_KG)
COMMON = {s.name: s for s in (RATE_HZ, LAB_PORT, BAND_RAD, VELOCITY_FRACTION)}
"""Options every experiment shares (the arm experiments too)."""
EXPERIMENTS: dict[str, dict[str, Setting]] = {
    "sweep": {s.name: s for s in _SWEEP},
    "augmented": {s.name: s for s in (DELAY_MS, Q_TOL, V_TOL, U_TOL, STEP)},
    "latency": {s.name: s for s in (SECONDS, RESOLUTION_MS)},
    "bryson": {s.name: s for s in (Q_TOL, V_TOL, U_TOL, STEP)},
    "mpc": {s.name: s for s in (U_MAX, HORIZON, MPC_DELAYS_MS, V_MAX, STEP)},
}
_ARM = (PAYLOAD_KG, PLANT_PAYLOAD_KG, ARM_Q_TOL, ARM_V_TOL, A_TOL)
_MOVE = (MOVE_S,)
EXPERIMENTS |= {
    "arm hover": {s.name: s for s in _ARM},
    "arm track": {s.name: s for s in (*_ARM, *_MOVE)},
    "arm payload": {s.name: s for s in (*_ARM, PAYLOAD_AFTER_KG)},
    "arm delay": {s.name: s for s in (*_ARM, *_MOVE, MAX_DELAY_MS, DELAY_STEP_MS)},
    "arm mpc": {s.name: s for s in _ARM},
}
"""Keyed by the words that pick the experiment on the command line (`arm track`)."""


def declare(
    parser: argparse.ArgumentParser, words: tuple[str, ...] = ()
) -> argparse.ArgumentParser:
    """`parser` with each declared flag's `type=` replaced by its declaration's check, its
    default by the declaration's, and every flag's help saying its unit and its default.

    The flags stay where `client.__main__` defines them; only their conversion changes, so
    an experiment added there without a declaration keeps argparse's own conversion. The
    shared options are checked in every sub-command, however deep (`arm track ...`). `words`
    are those a standalone parser stands for (("arm",) for `python -m client.experiments.arm`).
    """
    _declare(parser, COMMON, words)
    return parser


def _declare(
    parser: argparse.ArgumentParser, settings: dict[str, Setting], words: tuple[str, ...]
) -> None:
    for action in parser._actions:
        setting = settings.get(action.dest)
        if setting is not None and action.type is not None:
            action.type = setting.argtype()
            if setting.default is not None:  # the declaration's default, not one of its own
                action.default = setting.default
        elif action.dest in POSES:
            action.type = POSES[action.dest]
        if action.option_strings and action.help != argparse.SUPPRESS:
            action.help = _help(action, setting)
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                path = (*words, name)
                _declare(sub, {**COMMON, **EXPERIMENTS.get(" ".join(path), {})}, path)


def pose(text: str, joints: int = 6) -> tuple[float, ...]:
    """An argparse `type=` for a pose of the first `joints` joints ("0 1 1 0 0 0" or
    "0,1,1,0,0,0"), each within the range the WidowX AI's description gives it."""
    limits = standard_wxai_v0().joint_limits[:joints]
    allowed = f"{len(limits)} finite numbers, each within its joint's range: " + ", ".join(
        f"[{lim.position_min:.3g}, {lim.position_max:.3g}]" for lim in limits
    )
    try:
        values = tuple(float(x) for x in text.replace(",", " ").split())
    except ValueError:
        values = ()
    ok = len(values) == len(limits) and all(
        math.isfinite(v) and lim.position_min <= v <= lim.position_max
        for v, lim in zip(values, limits, strict=True)
    )
    if not ok:
        raise argparse.ArgumentTypeError(f"{text!r}: expected {allowed}")
    return values


def _start_pose(text: str) -> tuple[float, ...]:
    """sweep --start-pose: the six arm joints and the gripper."""
    return pose(text, 7)


POSES: dict[str, Callable[[str], tuple[float, ...]]] = {
    "q_star": pose,
    "q_goal": pose,
    "start_pose": _start_pose,
}
"""The poses a flag takes, by its destination: the arm experiments' six joints, the sweep's
seven (the gripper too), each a finite number within its joint's range."""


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
    if default is None or default is False or default is argparse.SUPPRESS or "default" in text:
        return text
    if isinstance(default, list | tuple):
        shown = " ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in default)
    else:
        shown = f"{default:g}" if isinstance(default, float) else str(default)
    return f"{text} (default {shown})"
