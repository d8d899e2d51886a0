"""Loop traces to rerun: one recording per run, streamed while the run fills its trace.

For a viewer, every `Trace` made while a sink is open becomes a live recording: the sink's own
thread sends the rows the loop has appended so far every `STREAM_PERIOD_S` (a chunk per
signal), never the loop's thread, which only appends to its lists. `record(name, trace)` ends
the run: the rest of the rows, the run's table, its name; a run still open when the next
starts was not kept by the experiment and is named so. Targets (`rerun_args.Target`):

* `save`: a folder, one `.rrd` per recorded run, written when the run ends (one chunk per
  signal: a chunk every 50 ms made files 2.4x larger, for no viewer). rerun encodes the run
  into its binary-stream sink (footer included); this thread writes those bytes under a hidden
  partial name and renames the file into place once it reads back, so a crash or a full disk
  leaves every finished run whole (`rerun DIR/*.rrd`) and nothing half-written under `*.rrd`.
  rerun's own file sink is not used: after ENOSPC its writer thread stops answering, and the
  next `disconnect()` (and rerun's exit hook) then wait for it forever; a write of our own
  fails with an `OSError` that says why;
* `serve`: this process hosts a gRPC server that keeps the history for viewers that come later;
* `connect`: a running viewer. rerun's gRPC sink blocks for about 5 s (and again on
  disconnect) when nobody listens, so each run first checks that the port answers and is
  dropped if it does not.
"""

from __future__ import annotations

import os
import queue
import socket
import sys
import threading
import time
import uuid
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from .loop import Trace, watch_traces
from .rerun_args import DEFAULT_GRPC_PORT, Target, recording_name
from .trace_views import blueprint, log_horizon, log_meta, log_rows, log_styles, rows_of

APP_ID = "inerve-client"
PROBE_TIMEOUT_S = 0.5
"""How long `connect` waits for a viewer's port before dropping a run (on the worker thread)."""
FLUSH_TIMEOUT_S = 10.0
"""`save`: how long rerun may take to encode a finished run before it counts as not saved."""
STREAM_PERIOD_S = 0.05
"""How often the worker sends what live runs appended (a viewer sees a run within 0.1 s)."""
BEGIN = "begin"


@dataclass
class LoggingCost:
    """What tracing costs: in the experiment's thread and on the worker."""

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


@dataclass
class _Run:
    """One recording on the worker: a live trace it streams, or a finished run's log."""

    seq: int
    rec: Any
    """None: dropped (nothing listens at `connect`)."""
    trace: Trace | None = None
    sent: int = 0
    """Rows sent while live, over every segment."""
    segment_start: int = 0
    """Of those, the rows of the segments before `trace` (a joined run's offset)."""
    partial: Path | None = None
    stream: Any = None
    """`save`: rerun's binary stream of the recording (`rerun.BinaryStream`)."""
    chunks: int = 0
    """Times new rows were sent while the run was live."""


@dataclass
class _Finish:
    name: str
    trace: Trace | None
    rows: dict[str, np.ndarray] | None
    meta: dict[str, Any]
    horizon: np.ndarray | None
    log: Callable[[Any], None] | None = None
    layout: Any = None
    rest: Callable[[Any], None] | None = None
    """With `log`: what to log instead when the run's rows were streamed while it ran."""
    ticks: int = 0


class TraceSink:
    """Where an experiment's traces go; `None` target: nowhere (and no rerun import)."""

    live = True
    """Stream every Trace made while the sink is open."""
    joins_traces = False
    """Runs are made of several traces (an experiment joining segments into one run): a run
    starts with `begin_run()`, each Trace made until its `submit` continues it, its times
    after the rows so far; traces made outside a run (an approach) are not streamed."""

    def __init__(self, target: Target | None, experiment: str) -> None:
        self.target = target
        self.experiment = experiment
        self.recorded: list[str] = []
        self.dropped: list[str] = []
        self.saved: list[str] = []
        """Runs already whole in the save folder (the rest are in flight or lost)."""
        self.files: list[Path] = []
        self.lost: list[str] = []
        """One message per run that could not be saved, and why."""
        self.streamed_chunks: dict[str, int] = {}
        """Per finished run: how many times its rows were sent while it was still running."""
        self.cost = LoggingCost()
        self.kind = target.kind if target else ""
        self.url: str | None = None
        self._server: Any = None
        self._queue: queue.Queue[_Finish | Trace | str | None] = queue.Queue()
        self._lock = threading.Lock()
        self._seq = 0
        self._thread: threading.Thread | None = None
        self._unwatch: Callable[[], None] | None = None
        if target is None:
            return
        # Imported here, not on the worker: the import holds the interpreter for a good
        # fraction of a second, which would make a realtime loop's ticks late.
        import rerun as rr

        if target.kind == "save":
            assert target.folder is not None
            target.folder.mkdir(parents=True, exist_ok=True)
        elif target.kind == "connect":
            if target.spawn:
                rr.spawn(port=target.port, connect=False)
            self.url = target.url
        else:
            # This stream owns the server; every run then connects to it as its own recording,
            # and the server keeps the history for viewers that come later.
            self._server = rr.RecordingStream(
                APP_ID, recording_id=f"{experiment}-{uuid.uuid4().hex[:8]}"
            )
            self.url = self._server.serve_grpc(grpc_port=target.port, default_blueprint=blueprint())
        self._thread = threading.Thread(target=self._work, name="rerun", daemon=True)
        self._thread.start()
        if self.live:
            self._unwatch = watch_traces(self._queue.put)

    def begin_run(self) -> None:
        """With `joins_traces`: the next Trace starts a new run (the loop's thread: cheap)."""
        if self._thread is not None:
            self._queue.put(BEGIN)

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
        """End a run: its last rows (copied, so the caller may reuse the trace) and its table.

        `horizon`: an MPC's predicted positions of joint 0, one row per tick (q_k … q_{k+N}).
        """
        if self._thread is None:
            return
        start = time.perf_counter()
        finish = _Finish(
            name,
            trace,
            rows_of(trace),
            {"run": name, **(meta or {})},
            None if horizon is None else np.array(horizon, dtype=float),
            ticks=len(trace),
        )
        self.recorded.append(name)
        self._queue.put(finish)
        with self._lock:
            self.cost.record_s += time.perf_counter() - start

    def submit(
        self,
        name: str,
        ticks: int,
        log: Callable[[Any], None],
        layout: Any,
        rest: Callable[[Any], None] | None = None,
    ) -> None:
        """Run `log(rec)` on the worker, into a recording of its own named after the run; with
        `joins_traces`, `rest(rec)` instead if the run's loop rows were streamed while it ran.

        `log` must only read what it captured: the caller goes on with the next run.
        """
        if self._thread is None:
            return
        start = time.perf_counter()
        self.recorded.append(name)
        self._queue.put(_Finish(name, None, None, {}, None, log, layout, rest, ticks))
        with self._lock:
            self.cost.record_s += time.perf_counter() - start

    # --- the worker thread -------------------------------------------------------------

    def _work(self) -> None:
        live: list[_Run] = []
        closing = False
        begun = False  # joins_traces: `begin_run` came, the next trace opens the run
        while not closing:
            try:
                item = self._queue.get(timeout=STREAM_PERIOD_S)
            except queue.Empty:
                item = False  # type: ignore[assignment]
            wall, cpu = time.perf_counter(), time.thread_time()
            try:
                if item is None:
                    closing = True
                elif isinstance(item, str):  # BEGIN
                    while live:
                        self._abandon(live.pop())
                    begun = True
                elif isinstance(item, Trace) and self.kind != "save":
                    if not self.joins_traces or begun:
                        # Runs are sequential: one still open when the next starts has ended
                        # without being recorded (a probe the experiment does not keep).
                        while live:
                            self._abandon(live.pop())
                        live.append(self._open(item))
                        begun = False
                    elif live:
                        self._join(live[-1], item)
                elif isinstance(item, _Finish):
                    if self.joins_traces and item.trace is None:
                        run = live[-1] if live else None
                    else:
                        run = next((r for r in live if r.trace is item.trace), None)
                    if run is not None:
                        live.remove(run)
                    self._finish(run, item)
                for run in live:
                    self._stream(run)
            except Exception as exc:  # the experiment's figures stand even if a trace is lost
                print(f"rerun: a trace was not written: {exc!r}", file=sys.stderr)
            finally:
                with self._lock:
                    self.cost.worker_s += time.perf_counter() - wall
                    self.cost.worker_cpu_s += time.thread_time() - cpu
        for run in live:
            self._abandon(run)

    def _open(self, trace: Trace | None, layout: Any = None) -> _Run:
        """A recording for a run that has just started (sinks attached, nothing logged)."""
        import rerun as rr

        self._seq += 1
        run = _Run(self._seq, None, trace)
        if self.kind == "connect" and not _listening(self.url or ""):
            if not self.dropped:
                print(f"rerun: nothing listens at {self.url}; traces are dropped", file=sys.stderr)
            return run
        rec = rr.RecordingStream(
            APP_ID, recording_id=f"{self.experiment}/{run.seq:03d}/{uuid.uuid4().hex[:8]}"
        )
        rec.set_log_time_enabled(False)  # `t` and `tick` are the timelines; ~14 % smaller
        layout = self.layout() if layout is None else layout
        if self.kind == "save":
            assert self.target is not None and self.target.folder is not None
            run.partial = self.target.folder / f".{self.experiment}-{run.seq:03d}.rrd.partial"
            run.stream = rr.binary_stream(rec)
            rec.send_blueprint(layout, make_active=False, make_default=True)
        else:
            rec.connect_grpc(self.url, default_blueprint=layout)
        rec.send_recording_name(recording_name(self.experiment, f"run {run.seq} (running)"))
        log_styles(rec)
        self.log_live_start(rec)
        run.rec = rec
        return run

    def _join(self, run: _Run, trace: Trace) -> None:
        """The next segment of an open run: its rows go after what the run holds."""
        self._stream(run)  # the segment before has ended: all of it
        run.trace, run.segment_start = trace, run.sent

    def layout(self) -> Any:
        """The blueprint a live recording opens with."""
        return blueprint()

    def log_live_start(self, rec: Any) -> None:
        """What a subclass logs when a live recording opens (static geometry, styles)."""

    def log_live_rows(self, rec: Any, rows: dict[str, np.ndarray], start: int) -> None:
        """New rows of a live run, `start` its first tick (a subclass adds its own views)."""
        log_rows(rec, rows, start)

    def _stream(self, run: _Run) -> None:
        if run.rec is None or run.trace is None:
            return
        rows = rows_of(run.trace, run.sent - run.segment_start)
        if len(rows["t"]):
            # A joined segment's clock starts at 0 again: it runs on after the rows so far.
            rows["t"] = rows["t"] + run.segment_start / run.trace.rate_hz
            self.log_live_rows(run.rec, rows, run.sent)
            run.sent += len(rows["t"])
            run.chunks += 1

    def _finish(self, run: _Run | None, item: _Finish) -> None:
        if run is None:
            run = self._open(None, item.layout)
        with self._lock:
            self.cost.runs += 1
            self.cost.ticks += item.ticks
        if run.rec is None:
            self.dropped.append(item.name)
            return
        rec = run.rec
        rec.send_recording_name(recording_name(self.experiment, item.name))
        if item.rows is None:
            self._stream(run)  # a joined run: its last segment's last rows
        if item.rest is not None and run.sent:
            item.rest(rec)
        elif item.log is not None:
            item.log(rec)
        if item.rows is not None:
            log_rows(rec, {k: v[run.sent :] for k, v in item.rows.items()}, run.sent)
            log_meta(rec, item.meta)
        if item.horizon is not None and item.rows is not None:
            rec.send_blueprint(blueprint(horizon=True), make_active=False, make_default=True)
            log_horizon(rec, item.rows, item.horizon)
        self.streamed_chunks[item.name] = run.chunks
        if run.partial is None:
            rec.flush()
            rec.disconnect()
            return
        final = run.partial.with_name(f"{self.experiment}-{run.seq:03d}-{_slug(item.name)}.rrd")
        try:
            data = run.stream.read(flush=True, flush_timeout_sec=FLUSH_TIMEOUT_S) or b""
            rec.disconnect()
            _write(run.partial, data)
            _check_whole(run.partial)
            os.replace(run.partial, final)
        except (OSError, RuntimeError) as exc:
            run.partial.unlink(missing_ok=True)
            self._lose(item.name, exc)
            return
        self.saved.append(item.name)
        self.files.append(final)

    def _abandon(self, run: _Run) -> None:
        """A live run the experiment did not record (an approach, a closing hold): its rows to
        the last, so a viewer holds all of it, and a name that says it was not kept."""
        if run.rec is not None:
            self._stream(run)
            name = f"run {run.seq} (not kept by the experiment)"
            run.rec.send_recording_name(recording_name(self.experiment, name))
            run.rec.disconnect()

    def _lose(self, name: str, exc: Exception) -> None:
        folder = self.target.folder if self.target else None
        held = f"{len(self.saved)} earlier run(s) are" if self.saved else "nothing is"
        message = f"rerun: run {name!r} not saved ({exc}); {held} in {folder}"
        print(message, file=sys.stderr)
        self.lost.append(message)

    # --- the caller's side again -------------------------------------------------------

    def log_text(self, title: str, text: str) -> None:
        """The experiment's printed table, beside the runs (served stream only)."""
        if self._server is not None:
            import rerun as rr

            self._server.log(f"/{_slug(title)}", rr.TextDocument(text), static=True)

    def close(self, timeout_s: float = 30.0) -> str | None:
        """Finish writing; returns what was written (folder or URL), or None.

        A served stream stays up until `stop()`, so a viewer can still connect.
        """
        if self._thread is None:
            return None
        if self._unwatch is not None:
            self._unwatch()
            self._unwatch = None
        self._queue.put(None)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            print(f"rerun: traces still being written after {timeout_s:g} s", file=sys.stderr)
        self._thread = None
        if self.kind == "save":
            return str(self.target.folder) if self.saved and self.target else None
        if self.kind == "connect" and self.dropped and len(self.dropped) == len(self.recorded):
            return None
        return self.url

    def stop(self) -> None:
        """Shut the served stream down (its viewers lose the connection)."""
        if self._server is not None:
            self._server.disconnect()
            self._server = None


def _write(path: Path, data: bytes) -> None:
    """The whole file, on the disk (fsync) before it is renamed into place."""
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _check_whole(path: Path) -> None:
    """RuntimeError unless the file reads back with rerun's footer (a full disk cuts it)."""
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer": what the check is for
        RrdReader(str(path)).store()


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
