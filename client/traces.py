"""Loop traces to rerun: one recording per run, written in batches so a 100 Hz loop never waits.

Targets: `save:PATH.rrd` (every run a recording of its own, appended to one file as it ends;
see `rrd_append`), `serve[:PORT]` (this process hosts a gRPC server; a viewer started later
still gets the history) and `connect[:URL]` (to a running viewer). Recordings are built and
sent on a background thread after each run, so a viewer that is slow or absent never stalls
the experiment: rerun's gRPC sink blocks for about 5 s (and again on disconnect) when nobody
listens, so `connect` first checks that the port answers and drops the run if it does not.
"""

from __future__ import annotations

import socket
import sys
import threading
import time
import uuid
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from .loop import Trace
from .rrd_append import AppendedRrd, encode, split_stream, write_whole

APP_ID = "inerve-client"
DEFAULT_GRPC_PORT = 9876
DEFAULT_CONNECT_URL = f"rerun+http://127.0.0.1:{DEFAULT_GRPC_PORT}/proxy"
GROUPS = {
    "position": ("q", "rad"),
    "velocity": ("qd", "rad/s"),
    "reference": ("reference", "rad"),
    "command": ("command", "effort"),
}
JOINT_NAMES = [f"j{j}" for j in range(7)]
PROBE_TIMEOUT_S = 0.5
"""How long `connect` waits for a viewer's port before dropping a run (on the worker thread)."""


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


def log_trace(rec: Any, trace: Trace, meta: dict[str, Any]) -> None:
    """Every signal of a trace as columns (one chunk per signal: cheap, and exact times)."""
    import rerun as rr

    a = trace.arrays()
    if len(trace) == 0:
        return
    times = [
        rr.TimeColumn("t", duration=a["t"]),
        rr.TimeColumn("tick", sequence=np.arange(len(trace))),
    ]
    for group, (key, _unit) in GROUPS.items():
        rec.log(f"/signals/{group}", rr.SeriesLines(names=JOINT_NAMES), static=True)
        rec.send_columns(
            f"/signals/{group}", indexes=times, columns=rr.Scalars.columns(scalars=a[key])
        )
    for key in ("rtt_ms", "lateness_ms"):
        values = np.nan_to_num(a[key], nan=0.0)
        rec.send_columns(
            f"/timing/{key}", indexes=times, columns=rr.Scalars.columns(scalars=values)
        )
    rec.log("/run", rr.TextDocument("\n".join(f"{k}: {v}" for k, v in meta.items())), static=True)


def log_horizon(rec: Any, trace: Trace, horizon: np.ndarray, joint: int = 0) -> None:
    """Each tick's predicted positions (one row per tick: q_k … q_{k+N}) beside the measured
    ones, in a 2-D view scrubbed by the timeline: x is the tick, y the position as a percentage
    of the step, negated because a 2-D view's y axis points down."""
    import rerun as rr

    a = trace.arrays()
    if len(trace) == 0:
        return
    step = float(a["reference"][0, joint]) or 1.0
    scale = -100.0 / step
    q = a["q"][:, joint] * scale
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
        rec.set_time("t", duration=float(a["t"][k]))
        plan = horizon[k] * scale
        strip = np.column_stack([k + np.arange(len(plan), dtype=float), plan])
        rec.log("/horizon/predicted", rr.LineStrips2D([strip], colors=[(230, 120, 30)], radii=0.3))
        rec.log("/horizon/now", rr.Points2D([[float(k), q[k]]], radii=1.0, colors=[(40, 90, 220)]))


@dataclass
class LoggingCost:
    """What tracing costs: in the experiment's thread (the snapshot) and on the worker."""

    runs: int = 0
    ticks: int = 0
    record_s: float = 0.0
    """Wall time `record()` took in the caller (between runs, never inside a loop tick)."""
    worker_s: float = 0.0
    """Wall time the worker spent building and sending recordings."""
    worker_cpu_s: float = 0.0
    """CPU time of that work (what competes with the loop for the interpreter)."""

    def summary(self) -> dict[str, float | int]:
        per_tick = 1e6 / self.ticks if self.ticks else 0.0
        return {
            "runs": self.runs,
            "ticks": self.ticks,
            "record_us_per_tick": self.record_s * per_tick,
            "worker_us_per_tick": self.worker_s * per_tick,
            "worker_cpu_us_per_tick": self.worker_cpu_s * per_tick,
        }


class TraceSink:
    """Where an experiment's traces go; `None` target: nowhere (and no rerun import)."""

    def __init__(self, target: str | None, experiment: str) -> None:
        self.target = target
        self.experiment = experiment
        self.recorded: list[str] = []
        self.dropped: list[str] = []
        self.saved: list[str] = []
        """Runs already in the save: target (the rest are in flight or lost)."""
        self.lost: list[str] = []
        """One message per run that could not be saved, and why."""
        self.cost = LoggingCost()
        kind, _, arg = (target or "").partition(":")
        if target is not None and kind not in ("save", "serve", "connect"):
            raise ValueError(f"--rerun {target!r}: expected save:PATH.rrd, serve[:PORT] or connect")
        if kind == "save" and not arg:
            raise ValueError("--rerun save: needs a path (save:PATH.rrd)")
        self.kind = kind
        if target is not None:
            # Imported here, not on the worker: the import holds the interpreter for a good
            # fraction of a second, which would make a realtime loop's ticks late.
            import rerun  # noqa: F401
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="rerun") if target else None
        self._futures: list[Future[None]] = []
        self._lock = threading.Lock()
        self._file = AppendedRrd(Path(arg)) if kind == "save" else None
        self._server: Any = None
        self.url: str | None = None
        if kind == "connect":
            self.url = arg or DEFAULT_CONNECT_URL
        if kind == "serve":
            import rerun as rr

            # This stream owns the server; every run then connects to it as its own recording,
            # and the server keeps the history for viewers that come later.
            self._server = rr.RecordingStream(
                APP_ID, recording_id=f"{experiment}-{uuid.uuid4().hex[:8]}"
            )
            port = int(arg) if arg else DEFAULT_GRPC_PORT
            self.url = self._server.serve_grpc(grpc_port=port, default_blueprint=blueprint())

    @property
    def serving(self) -> bool:
        return self._server is not None

    def record(
        self,
        name: str,
        trace: Trace,
        meta: dict[str, Any] | None = None,
        horizon: np.ndarray | None = None,
    ) -> None:
        """Hand a finished run to the worker (a copy, so the caller may reuse the trace).

        `horizon`: an MPC's predicted positions of joint 0, one row per tick (q_k … q_{k+N}).
        """
        if self._pool is None:
            return
        snapshot = Trace(
            trace.rate_hz,
            list(trace.t),
            list(trace.q),
            list(trace.qd),
            list(trace.reference),
            list(trace.command),
            list(trace.rtt_ms),
            list(trace.lateness_ms),
            trace.deadline_misses,
            trace.stale_ticks,
            trace.error_state,
        )
        meta = {"run": name, **(meta or {})}
        predicted = None if horizon is None else np.array(horizon, dtype=float)

        def log(rec: Any) -> None:
            log_trace(rec, snapshot, meta)
            if predicted is not None:
                log_horizon(rec, snapshot, predicted)

        self.submit(name, len(snapshot), log, blueprint(horizon=predicted is not None))

    def submit(self, name: str, ticks: int, log: Callable[[Any], None], layout: Any) -> None:
        """Run `log(rec)` on the worker, into a recording of its own named after the run.

        `log` must only read what it captured: the caller goes on with the next run.
        """
        if self._pool is None:
            return
        start = time.perf_counter()
        self.recorded.append(name)
        self._futures.append(self._pool.submit(self._write, name, ticks, log, layout))
        with self._lock:
            self.cost.record_s += time.perf_counter() - start

    def _write(self, name: str, ticks: int, log: Callable[[Any], None], layout: Any) -> None:
        import rerun as rr

        wall, cpu = time.perf_counter(), time.thread_time()
        try:
            if self.kind == "connect" and not _listening(self.url or DEFAULT_CONNECT_URL):
                if not self.dropped:
                    print(
                        f"rerun: nothing listens at {self.url}; traces are dropped",
                        file=sys.stderr,
                    )
                self.dropped.append(name)
                return
            rec = rr.RecordingStream(
                APP_ID, recording_id=f"{self.experiment}/{name}/{uuid.uuid4().hex[:8]}"
            )
            rec.set_log_time_enabled(False)  # `t` and `tick` are the timelines; ~14 % smaller
            if self._file is not None:

                def content(rec: Any) -> None:
                    rec.send_blueprint(layout, make_active=False, make_default=True)
                    log(rec)

                self._save(name, encode(rec, content))
            else:
                rec.connect_grpc(self.url, default_blueprint=layout)
                log(rec)
                rec.disconnect()
        finally:
            with self._lock:
                self.cost.runs += 1
                self.cost.ticks += ticks
                self.cost.worker_s += time.perf_counter() - wall
                self.cost.worker_cpu_s += time.thread_time() - cpu

    def _save(self, name: str, data: bytes) -> None:
        """Append one run to the target (worker thread; never raises, says what it lost)."""
        assert self._file is not None
        try:
            self._file.append(split_stream(data))
            self.saved.append(name)
        except ValueError as exc:
            # Framing this module does not know (another rerun version): the run is still a
            # complete .rrd of its own, so it is kept beside the target.
            beside = self._file.path.with_name(f"{self._file.path.stem}.{_slug(name)}.rrd")
            try:
                write_whole(beside, data)
                print(f"rerun: run {name!r} kept as {beside} ({exc})", file=sys.stderr)
            except OSError as err:
                self._lose(name, err)
        except OSError as exc:
            self._lose(name, exc)

    def _lose(self, name: str, exc: Exception) -> None:
        assert self._file is not None
        held = f"{len(self.saved)} earlier run(s) are" if self.saved else "nothing is"
        message = f"rerun: run {name!r} not saved ({exc}); {held} in {self._file.path}"
        print(message, file=sys.stderr)
        self.lost.append(message)

    def log_text(self, title: str, text: str) -> None:
        """The experiment's printed table, beside the runs (served stream or its own run)."""
        if self._server is not None:
            import rerun as rr

            self._server.log(f"/{_slug(title)}", rr.TextDocument(text), static=True)

    def close(self, timeout_s: float = 30.0) -> str | None:
        """Finish writing; returns what was written (path or URL), or None.

        A served stream stays up until `stop()`, so a viewer can still connect.
        """
        if self._pool is None:
            return None
        deadline = time.monotonic() + timeout_s
        for future in self._futures:
            try:
                future.result(timeout=max(0.0, deadline - time.monotonic()))
            except Exception as exc:  # the experiment's figures stand even if a trace is lost
                print(f"rerun: a trace was not written: {exc!r}", file=sys.stderr)
        self._pool.shutdown(wait=False)
        if self._file is not None:
            if not self.saved:
                return None
            why = self._file.finish()
            if why is not None:
                print(
                    f"rerun: {self._file.path} holds all {len(self.saved)} saved run(s) but no "
                    f"index ({why}); rerun reads it by scanning",
                    file=sys.stderr,
                )
            return str(self._file.path)
        if self.kind == "connect" and self.dropped and len(self.dropped) == len(self.recorded):
            return None
        return self.url

    def stop(self) -> None:
        """Shut the served stream down (its viewers lose the connection)."""
        if self._server is not None:
            self._server.disconnect()
            self._server = None


def _listening(url: str) -> bool:
    """Whether a TCP connection to the URL's host and port is accepted (a viewer is up)."""
    parts = urlsplit(url.removeprefix("rerun+"))
    host, port = parts.hostname or "127.0.0.1", parts.port or DEFAULT_GRPC_PORT
    try:
        with socket.create_connection((host, port), timeout=PROBE_TIMEOUT_S):
            return True
    except OSError:
        return False


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
