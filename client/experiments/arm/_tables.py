"""The arm experiments' shared table pieces (mrad columns, limits hit, settling, titles)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from ...arm.model import N as NJ


def mrad(values: Sequence[float]) -> str:
    return " ".join(f"{1e3 * v:6.1f}" for v in values)


def limits_text(row: dict[str, Any]) -> str:
    hit = row["limits"]
    parts = []
    if hit["error_state"] != "none":
        parts.append(hit["error_state"])
    if hit["effort_saturated"]:
        parts.append("effort j" + ",".join(map(str, hit["effort_saturated"])))
    if hit["position_outside"]:
        parts.append("position j" + ",".join(map(str, hit["position_outside"])))
    if hit["velocity_over"]:
        parts.append("velocity j" + ",".join(map(str, hit["velocity_over"])))
    return "; ".join(parts) or "none"


def settle_text(value: float | None) -> str:
    return "never" if value is None else f"{value:.2f}s"


def error_table(rows: list[dict[str, Any]], width: int = 16) -> list[str]:
    joints = " ".join(f"{'j' + str(j):>6}" for j in range(NJ))
    lines = [
        f"{'controller':<{width}} {'(mrad)':<5} {joints}   {'peak |u|/max':>14}  "
        f"{'settle':>7}  limits"
    ]
    for row in rows:
        peak_u = f"{row['peak_effort_ratio']:.2f} (j{row['peak_effort_joint']})"
        lines.append(
            f"{row['controller']:<{width}} {'rms':<5} {mrad(row['rms_rad'])}   {peak_u:>14}  "
            f"{settle_text(row['settle_s']):>7}  {limits_text(row)}"
        )
        lines.append(f"{'':<{width}} {'peak':<5} {mrad(row['peak_rad'])}")
    return lines


def host_loop_lines(rows: list[dict[str, Any]]) -> list[str]:
    """A realtime loop that missed deadlines says so (virtual time never does)."""
    misses = sum(int(r.get("deadline_misses", 0)) for r in rows)
    stale = sum(int(r.get("stale_ticks", 0)) for r in rows)
    if not misses and not stale:
        return []
    return [f"host loop: {misses} deadline misses, {stale} ticks on a stale sample"]


def title(result: dict[str, Any], what: str) -> str:
    return (
        f"arm {what} on the {result.get('target', 'emulator')} ({result['clock']} clock, "
        f"delay at {result.get('delay_at', 'link')}, {result['rate_hz']:g} Hz host "
        f"loop, {result['mode']} mode, payload told {result['payload_kg_told']:g} kg, plant "
        f"{result['payload_kg_plant']:g} kg)"
    )
