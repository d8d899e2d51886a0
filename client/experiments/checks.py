"""An experiment's own checks: what it expected, what it measured, and whether that passed.

Every experiment's result carries `checks`, a list of `Check.as_dict()`: the lesson's
checkpoints for `bryson`, "this row should settle and did, within the band its flags give" for
`sweep`, "MPC never commanded outside the budget" for `mpc`, and so on. `python -m client`
prints the failed ones in one block on stderr and exits 1 when any failed, so CI can gate on
the experiment's physics and not only on the program running to its end. A check states its
expectation in words a person reads ("0.52 ± 0.005 s") and its measurement as a JSON value;
`passed` is decided once, where the check is made, never re-derived from the text.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

Measured = float | int | bool | str | None
EDGE = 1e-9
"""Relative slack at a tolerance's edge: figures quantised to host ticks (0.54 − 0.52 s) land on
it up to rounding, and a value exactly at the tolerance passes."""


@dataclass(frozen=True)
class Check:
    """One expectation of an experiment, and what the run gave."""

    name: str
    expected: str
    measured: Measured
    passed: bool
    unit: str = ""

    @classmethod
    def near(
        cls, name: str, measured: float | None, target: float, tol: float, unit: str = ""
    ) -> Check:
        """|measured − target| <= tol (None or a non-finite measurement fails)."""
        ok = (
            measured is not None
            and math.isfinite(measured)
            and abs(measured - target) <= tol + EDGE * max(1.0, abs(target))
        )
        return cls(name, f"{_num(target)} ± {_num(tol)}{_u(unit)}", measured, ok, unit)

    @classmethod
    def at_most(cls, name: str, measured: float | None, limit: float, unit: str = "") -> Check:
        ok = (
            measured is not None
            and math.isfinite(measured)
            and measured <= limit + EDGE * max(1.0, abs(limit))
        )
        return cls(name, f"<= {_num(limit)}{_u(unit)}", measured, ok, unit)

    @classmethod
    def at_least(cls, name: str, measured: float | None, limit: float, unit: str = "") -> Check:
        ok = (
            measured is not None
            and math.isfinite(measured)
            and measured >= limit - EDGE * max(1.0, abs(limit))
        )
        return cls(name, f">= {_num(limit)}{_u(unit)}", measured, ok, unit)

    @classmethod
    def equal(cls, name: str, measured: Measured, expected: Measured, unit: str = "") -> Check:
        return cls(name, f"{_show(expected)}{_u(unit)}", measured, measured == expected, unit)

    @classmethod
    def settles(cls, name: str, settle_s: float | None, within_s: float) -> Check:
        """A step response that should settle did, no later than `within_s` (None: never)."""
        return cls.at_most(name, settle_s, within_s, "s")

    @classmethod
    def never_settles(cls, name: str, settle_s: float | None) -> Check:
        """A loop the analysis says diverges did not settle (None: it never did)."""
        return cls(name, "never settles (diverges)", settle_s, settle_s is None, "s")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def line(self) -> str:
        return (
            f"{self.name}: expected {self.expected}, measured {_show(self.measured)}{_u(self.unit)}"
        )


def as_dicts(checks: Iterable[Check]) -> list[dict[str, Any]]:
    return [c.as_dict() for c in checks]


def failed(result: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The checks of a result (as its JSON holds them) that did not pass."""
    return [c for c in result.get("checks", ()) if not c["passed"]]


def format_failures(experiment: str, checks: Sequence[Mapping[str, Any]]) -> str:
    """One block for stderr: a heading, then one line per failed check."""
    total = len(checks)
    bad = [Check(**c) for c in checks if not c["passed"]]
    lines = [f"{experiment}: {len(bad)} of {total} checks failed"]
    lines += [f"  FAILED {c.line()}" for c in bad]
    return "\n".join(lines)


def format_summary(checks: Sequence[Mapping[str, Any]]) -> str:
    """One line for the table: how many checks passed."""
    ok = sum(1 for c in checks if c["passed"])
    return f"checks: {ok} of {len(checks)} passed" + ("" if ok == len(checks) else " (see stderr)")


def _num(x: float) -> str:
    return f"{x:.6g}"


def _u(unit: str) -> str:
    return f" {unit}" if unit else ""


def _show(value: Measured) -> str:
    if value is None:
        return "none"
    if isinstance(value, float):
        return _num(value)
    return str(value)
