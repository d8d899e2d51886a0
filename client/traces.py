"""Loop traces to rerun: one recording per run, written in batches so a 100 Hz loop never waits.

Targets: `save:PATH.rrd` (every run a recording of its own, merged into one file with rerun's
own `rrd merge`), `serve` (this process hosts a gRPC server; a viewer started later still gets
the history) and `connect[:URL]` (to a running viewer). Recordings are built and sent on a
background thread after each run, so a viewer that is slow or absent never stalls the
experiment (rerun's gRPC sink blocks for seconds when nobody listens).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import uuid
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from .loop import Trace

APP_ID = "inerve-client"
GROUPS = {
    "position": ("q", "rad"),
    "velocity": ("qd", "rad/s"),
    "reference": ("reference", "rad"),
    "command": ("command", "effort"),
}
JOINT_NAMES = [f"j{j}" for j in range(7)]


def blueprint() -> Any:
    import rerun.blueprint as rrb

    views = [rrb.TimeSeriesView(name=group, origin=f"/signals/{group}") for group in GROUPS]
    timing = rrb.TimeSeriesView(name="loop timing (ms)", origin="/timing")
    return rrb.Blueprint(
        rrb.Vertical(rrb.Grid(*views, grid_columns=2), timing, row_shares=[3, 1]),
        rrb.TimePanel(timeline="t"),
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


class TraceSink:
    """Where an experiment's traces go; `None` target: nowhere (and no rerun import)."""

    def __init__(self, target: str | None, experiment: str) -> None:
        self.target = target
        self.experiment = experiment
        self.recorded: list[str] = []
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="rerun") if target else None
        self._futures: list[Future[None]] = []
        self._tmp = (
            Path(tempfile.mkdtemp(prefix="rrd-")) if target and target.startswith("save:") else None
        )
        self._files: list[Path] = []
        self._served: Any = None
        self.url: str | None = None
        if target == "serve":
            import rerun as rr

            self._served = rr.RecordingStream(
                APP_ID, recording_id=f"{experiment}-{uuid.uuid4().hex[:8]}"
            )
            self.url = self._served.serve_grpc(default_blueprint=blueprint())

    def record(self, name: str, trace: Trace, meta: dict[str, Any] | None = None) -> None:
        if self._pool is None:
            return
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

    def _write(self, name: str, trace: Trace, meta: dict[str, Any]) -> None:
        import rerun as rr

        if self._served is not None:
            # One served stream: each run under its own subtree.
            log_trace(_Prefixed(self._served, f"/runs/{_slug(name)}"), trace, meta)
            return
        rec = rr.RecordingStream(
            APP_ID, recording_id=f"{self.experiment}/{name}/{uuid.uuid4().hex[:8]}"
        )
        rec.set_log_time_enabled(False) if hasattr(rec, "set_log_time_enabled") else None
        assert self.target is not None
        if self._tmp is not None:
            path = self._tmp / f"{len(self._files):03d}.rrd"
            self._files.append(path)
            rec.save(path, default_blueprint=blueprint())
        else:
            url = self.target.partition(":")[2] or None
            rec.connect_grpc(url, default_blueprint=blueprint())
        log_trace(rec, trace, meta)
        rec.disconnect()

    def close(self, timeout_s: float = 30.0) -> str | None:
        """Finish writing; returns what was written (path or URL), or None."""
        if self._pool is None:
            return None
        for future in self._futures:
            try:
                future.result(timeout=timeout_s)
            except Exception as exc:  # the experiment's figures stand even if a trace is lost
                print(f"rerun: a trace was not written: {exc}", file=sys.stderr)
        self._pool.shutdown(wait=False)
        if self._tmp is not None and self.target is not None:
            out = Path(self.target.partition(":")[2])
            out.parent.mkdir(parents=True, exist_ok=True)
            merge_rrd(self._files, out)
            shutil.rmtree(self._tmp, ignore_errors=True)
            return str(out)
        return self.url or self.target


class _Prefixed:
    """A recording stream whose entity paths live under a prefix."""

    def __init__(self, rec: Any, prefix: str) -> None:
        self._rec, self._prefix = rec, prefix

    def log(self, path: str, *args: Any, **kwargs: Any) -> None:
        self._rec.log(self._prefix + path, *args, **kwargs)

    def send_columns(self, path: str, **kwargs: Any) -> None:
        self._rec.send_columns(self._prefix + path, **kwargs)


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
