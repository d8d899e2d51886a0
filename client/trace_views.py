"""What a run's recording shows: the loop's signals as time series, the MPC's horizon, the
layout. Pure logging into a given recording stream; `traces.TraceSink` decides when and where.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .loop import Trace

GROUPS = {
    "position": ("q", "rad"),
    "velocity": ("qd", "rad/s"),
    "reference": ("reference", "rad"),
    "command": ("command", "effort"),
}
JOINT_NAMES = [f"j{j}" for j in range(7)]
ROW_KEYS = ("t", "q", "qd", "reference", "command", "rtt_ms", "lateness_ms")


def blueprint(horizon: bool = False) -> Any:
    import rerun.blueprint as rrb

    # Legends where the step response leaves room: position and reference end high, velocity
    # and command end at zero.
    corner = {
        "position": rrb.Corner2D.RightBottom,
        "reference": rrb.Corner2D.RightBottom,
        "velocity": rrb.Corner2D.RightTop,
        "command": rrb.Corner2D.RightTop,
    }
    views = [
        rrb.TimeSeriesView(
            name=f"{group} ({unit})",
            origin=f"/signals/{group}",
            plot_legend=rrb.PlotLegend(corner=corner[group]),
        )
        for group, (_key, unit) in GROUPS.items()
    ]
    timing = rrb.TimeSeriesView(
        name="loop timing (ms)",
        origin="/timing",
        plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightTop),
    )
    rows: list[Any] = [rrb.Grid(*views, grid_columns=2), timing]
    if horizon:
        predicted = rrb.Spatial2DView(
            name="MPC: the horizon it predicted at this tick, and what happened (x: tick, "
            "up: % of the step)",
            origin="/horizon",
        )
        rows.insert(1, predicted)
    return rrb.Blueprint(
        rrb.Vertical(*rows, row_shares=[3, 2, 1] if horizon else [3, 1]),
        rrb.TimePanel(timeline="t", state="collapsed"),
        collapse_panels=True,
    )


def rows_of(trace: Trace, start: int = 0) -> dict[str, np.ndarray]:
    """The trace's rows from `start` to what every list holds now, as arrays (copies).

    Safe while the loop appends from another thread: it appends `t` first and the timing last,
    so the shortest list bounds the rows that are complete.
    """
    n = min(len(getattr(trace, key)) for key in ROW_KEYS)
    return {key: np.array(getattr(trace, key)[start:n], dtype=float) for key in ROW_KEYS}


def log_styles(rec: Any) -> None:
    import rerun as rr

    for group in GROUPS:
        rec.log(f"/signals/{group}", rr.SeriesLines(names=JOINT_NAMES), static=True)


def log_rows(rec: Any, rows: dict[str, np.ndarray], start: int = 0) -> None:
    """Rows of a trace as columns, ticks counted from `start` (one chunk per signal: cheap,
    and exact times)."""
    import rerun as rr

    n = len(rows["t"])
    if n == 0:
        return
    times = [
        rr.TimeColumn("t", duration=rows["t"]),
        rr.TimeColumn("tick", sequence=np.arange(start, start + n)),
    ]
    for group, (key, _unit) in GROUPS.items():
        rec.send_columns(
            f"/signals/{group}", indexes=times, columns=rr.Scalars.columns(scalars=rows[key])
        )
    for key in ("rtt_ms", "lateness_ms"):
        values = np.nan_to_num(rows[key], nan=0.0)
        rec.send_columns(
            f"/timing/{key}", indexes=times, columns=rr.Scalars.columns(scalars=values)
        )


def log_meta(rec: Any, meta: dict[str, Any]) -> None:
    import rerun as rr

    rec.log("/run", rr.TextDocument("\n".join(f"{k}: {v}" for k, v in meta.items())), static=True)


def log_trace(rec: Any, trace: Trace, meta: dict[str, Any]) -> None:
    """A whole finished trace: styles, every row, the run's table."""
    if len(trace) == 0:
        return
    log_styles(rec)
    log_rows(rec, rows_of(trace))
    log_meta(rec, meta)


def log_horizon(rec: Any, rows: dict[str, np.ndarray], horizon: np.ndarray, joint: int = 0) -> None:
    """Each tick's predicted positions (one row per tick: q_k … q_{k+N}) beside the measured
    ones, in a 2-D view scrubbed by the timeline: x is the tick, y the position as a percentage
    of the step, negated because a 2-D view's y axis points down."""
    import rerun as rr

    if len(rows["t"]) == 0:
        return
    step = float(rows["reference"][0, joint]) or 1.0
    scale = -100.0 / step
    q = rows["q"][:, joint] * scale
    ticks = np.arange(len(q), dtype=float)
    rec.log(
        "/horizon/measured",
        rr.LineStrips2D([np.column_stack([ticks, q])], colors=[(160, 160, 160)], radii=0.15),
        static=True,
    )
    rec.log(
        "/horizon/target",
        rr.LineStrips2D([[[0.0, -100.0], [float(len(q)), -100.0]]], colors=[(80, 160, 80)]),
        static=True,
    )
    for k in range(min(len(q), len(horizon))):
        rec.set_time("tick", sequence=k)
        rec.set_time("t", duration=float(rows["t"][k]))
        plan = horizon[k] * scale
        strip = np.column_stack([k + np.arange(len(plan), dtype=float), plan])
        rec.log("/horizon/predicted", rr.LineStrips2D([strip], colors=[(230, 120, 30)], radii=0.3))
        rec.log("/horizon/now", rr.Points2D([[float(k), q[k]]], radii=1.0, colors=[(40, 90, 220)]))
