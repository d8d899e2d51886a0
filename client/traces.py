"""Loop traces to rerun: one recording per run, written in batches so a 100 Hz loop never waits.

Targets: `save:PATH.rrd` (every run a recording of its own, merged into one file with rerun's
own `rrd merge`), `serve[:PORT]` (this process hosts a gRPC server; a viewer started later
still gets the history) and `connect[:URL]` (to a running viewer). Recordings are built and
sent on a background thread after each run, so a viewer that is slow or absent never stalls
the experiment: rerun's gRPC sink blocks for about 5 s (and again on disconnect) when nobody
listens, so `connect` first checks that the port answers and drops the run if it does not.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from .loop import Trace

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


def blueprint() -> Any:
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
    return rrb.Blueprint(
        rrb.Vertical(rrb.Grid(*views, grid_columns=2), timing, row_shares=[3, 1]),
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
        """Runs already merged into the save: target (the rest are in flight or lost)."""
        self.lost: list[str] = []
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
        self._tmp = Path(tempfile.mkdtemp(prefix="rrd-")) if kind == "save" else None
        self._files: list[Path] = []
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

    def record(self, name: str, trace: Trace, meta: dict[str, Any] | None = None) -> None:
        """Hand a finished run to the worker (a copy, so the caller may reuse the trace)."""
        if self._pool is None:
            return
        start = time.perf_counter()
        self.recorded.append(name)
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
        self._futures.append(
            self._pool.submit(self._write, name, snapshot, {"run": name, **(meta or {})})
        )
        with self._lock:
            self.cost.record_s += time.perf_counter() - start

    def _write(self, name: str, trace: Trace, meta: dict[str, Any]) -> None:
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
            if self._tmp is not None:
                path = self._tmp / f"{len(self._files):03d}.rrd"
                self._files.append(path)
                rec.save(path, default_blueprint=blueprint())
            else:
                rec.connect_grpc(self.url, default_blueprint=blueprint())
            log_trace(rec, trace, meta)
            rec.disconnect()
            if self._tmp is not None:
                self._fold(path)
        finally:
            with self._lock:
                self.cost.runs += 1
                self.cost.ticks += len(trace)
                self.cost.worker_s += time.perf_counter() - wall
                self.cost.worker_cpu_s += time.thread_time() - cpu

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
        if self._tmp is not None and self.target is not None:
            out = Path(self.target.partition(":")[2])
            shutil.rmtree(self._tmp, ignore_errors=True)
            return str(out) if self.saved else None
        if self.kind == "connect" and self.dropped and len(self.dropped) == len(self.recorded):
            return None
        return self.url

    def _fold(self, part: Path) -> None:
        """Merge a finished run into the target at once (worker thread; never raises).

        Each run lands in the target as it ends, written beside it and renamed, so a later
        failure (a full disk) leaves every run recorded before it in place and never a
        truncated file.
        """
        assert self.target is not None
        out = Path(self.target.partition(":")[2])
        partial = out.with_name(out.name + ".partial")
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
            # The first run replaces whatever an earlier invocation left at the target.
            merge_rrd([out, part] if self.saved and _readable(out) else [part], partial)
            if not _readable(partial):
                raise OSError(f"{partial} is incomplete")
            os.replace(partial, out)
            self.saved.append(part.stem)
        except (OSError, subprocess.CalledProcessError) as exc:
            with contextlib.suppress(OSError):
                partial.unlink()
            beside = out.with_name(f"{out.stem}.run{part.stem}.rrd")
            try:  # a rename needs no space: a complete run is kept, named, beside the target
                if _readable(part):
                    shutil.move(part, beside)
                    kept = f"kept as {beside}"
                else:
                    kept = "incomplete, dropped"
            except OSError:
                kept = "lost"
            message = f"rerun: run {part.stem} not merged into {out} ({exc}); {kept}"
            print(message, file=sys.stderr)
            self.lost.append(message)
        finally:
            with contextlib.suppress(OSError):
                part.unlink()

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


def _readable(path: Path) -> bool:
    """Whether rerun reads `path` as a complete recording file (footer included)."""
    try:
        if path.stat().st_size == 0:
            return False
        from rerun.chunk import RrdReader

        return bool(RrdReader(str(path)).recordings())
    except Exception:
        return False


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def rerun_cli() -> list[str]:
    exe = Path(sys.executable).with_name("rerun")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "rerun"]


def merge_rrd(parts: list[Path], out: Path) -> None:
    """Several recordings in one file (rerun's own merge keeps each recording separate)."""
    if len(parts) == 1:
        shutil.copy(parts[0], out)
        return
    subprocess.run(
        [*rerun_cli(), "rrd", "merge", *map(str, parts), "-o", str(out)],
        check=True,
        capture_output=True,
    )
