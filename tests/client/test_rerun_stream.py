"""Runs stream while they run, and a save folder survives a killed client.

The viewer is rerun's own server in a headless stand-in, `rerun --save FILE --port P`, which
writes what it receives; its file has no footer while it runs, so it is read as a stream.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import textwrap
import warnings
from collections.abc import Callable, Iterator
from functools import partial
from pathlib import Path

import numpy as np
import pytest

from client.loop import Trace
from client.rerun_args import Target
from client.trace_views import GROUPS
from client.traces import TraceSink
from harness.process import wait_until
from hostio.ports import free_port

rerun_chunk = pytest.importorskip("rerun.chunk")

until = partial(wait_until, interval=0.05)
"""Polls what another process writes (no event crosses the process boundary); a file
read every 50 ms is often enough."""


def rerun_cli() -> list[str]:
    """rerun's CLI beside this interpreter (the wheel's console script), else `-m rerun`."""
    exe = Path(sys.executable).with_name("rerun")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "rerun"]


def rows_per_signal(path: Path) -> dict[str, int]:
    """Rows of every /signals entity over the recordings in a file another process writes."""
    if not path.exists():
        return {}
    counts: dict[str, int] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer": the stand-in is still writing
        try:
            reader = rerun_chunk.RrdReader(str(path))
            for store in reader.recordings():
                chunks = reader.stream(store=store).filter(content="/signals/**", is_static=False)
                for chunk in chunks.to_chunks():
                    counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
        except Exception:  # a half-written chunk at the end of the file: read again later
            return {}
    return counts


@contextlib.contextmanager
def stand_in(*args: str) -> Iterator[subprocess.Popen[bytes]]:
    """The headless viewer stand-in, in its own process group (the CLI wraps a binary)."""
    proc = subprocess.Popen(
        [*rerun_cli(), *args],
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        yield proc
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)


def listening(port: int) -> Callable[[], bool]:
    def check() -> bool:
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0

    return check


def append_rows(trace: Trace, n: int) -> None:
    """What the host loop does each tick, n times (t first, the timing last)."""
    for _ in range(n):
        k = len(trace.t)
        trace.t.append(k * 0.01)
        trace.q.append(np.full(7, float(k)))
        trace.qd.append(np.zeros(7))
        trace.reference.append(np.full(7, 0.05))
        trace.command.append(np.zeros(7))
        trace.rtt_ms.append(0.1)
        trace.lateness_ms.append(0.0)


def test_a_viewer_sees_a_run_before_it_ends(tmp_path: Path) -> None:
    port = free_port()
    live = tmp_path / "live.rrd"
    with stand_in("--save", str(live), "--port", str(port)):
        until(listening(port), 30, "the stand-in viewer's port")
        sink = TraceSink(Target("connect", url=f"rerun+http://127.0.0.1:{port}/proxy"), "live")
        try:
            trace = Trace(100.0)  # a run starts: the sink's thread streams it from now on
            append_rows(trace, 50)
            until(
                lambda: rows_per_signal(live).get("/signals/position", 0) >= 50,
                30,
                "the running run's first rows in the viewer",
            )
            append_rows(trace, 30)  # not recorded yet: the run is still going
            until(
                lambda: rows_per_signal(live).get("/signals/position", 0) == 80,
                30,
                "the later rows, still before the run ends",
            )
            sink.record("a", trace)
        finally:
            assert sink.close() is not None
        assert sink.streamed_chunks["a"] >= 2
        until(
            lambda: all(rows_per_signal(live).get(f"/signals/{g}") == 80 for g in GROUPS),
            30,
            "every signal of the finished run, each row once",
        )


CLIENT = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    sys.path.insert(0, {root!r})
    sys.path.insert(0, {tests!r})
    from client.loop import Trace
    from client.rerun_args import Target
    from client.traces import TraceSink
    from test_rerun_stream import append_rows
    sink = TraceSink(Target.save(Path({folder!r})), "kill")
    for name, n in (("a", 120), ("b", 80)):
        trace = Trace(100.0)
        append_rows(trace, n)
        sink.record(name, trace)
    deadline = time.monotonic() + 60
    while len(sink.saved) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    running = Trace(100.0)
    append_rows(running, 10)
    print("saved", *sink.saved, flush=True)
    while time.monotonic() < deadline:  # a run that never ends, until the test kills us
        append_rows(running, 1)
        time.sleep(0.01)
    """
)


def test_a_killed_client_leaves_every_finished_run_whole(tmp_path: Path) -> None:
    folder = tmp_path / "runs"
    root = str(Path(__file__).resolve().parents[2])
    code = CLIENT.format(root=root, tests=str(Path(__file__).parent), folder=str(folder))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().split() == [b"saved", b"a", b"b"]  # c is running
    finally:
        proc.kill()  # SIGKILL mid-run: no finally, no atexit, no footer
        proc.wait(10)
    assert proc.returncode == -signal.SIGKILL
    files = sorted(folder.glob("*.rrd"))  # what `rerun DIR/*.rrd` opens
    assert [f.name for f in files] == ["kill-001-a.rrd", "kill-002-b.rrd"]
    assert sorted(folder.iterdir()) == files  # and nothing else: no half-written run
    for path, n in zip(files, (120, 80), strict=True):
        rerun_chunk.RrdReader(str(path)).store()  # footer and all: whole
        assert rows_per_signal(path) == {f"/signals/{g}": n for g in GROUPS}


def entity_rows(path: Path, entity: str) -> int:
    """Rows of one entity over the recordings in a file another process writes."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            reader = rerun_chunk.RrdReader(str(path))
            return sum(
                c.num_rows
                for s in reader.recordings()
                for c in reader.stream(store=s).filter(content=entity, is_static=False).to_chunks()
            )
        except Exception:  # not there yet, or a half-written chunk: read again later
            return 0


@pytest.mark.parametrize("meshes", [False, True], ids=["stick figure", "meshes"])
def test_an_arm_run_streams_as_one_recording_with_the_arm_moving(
    tmp_path: Path, meshes: bool
) -> None:
    from client.arm.meshes import mesh_folder
    from client.arm.viz import LINK_PATHS, ArmTraceSink
    from protocol.description import standard_wxai_v0

    if meshes and mesh_folder() is None:
        pytest.skip("no arm meshes installed (pip install .[meshes])")
    port = free_port()
    live = tmp_path / "live.rrd"
    # The last moving link: its transform is what a tick of the arm logs.
    link_6 = "/arm_mesh/joint_transforms/joint_5" if meshes else f"/arm/{LINK_PATHS[-1]}"
    with stand_in("--save", str(live), "--port", str(port)):
        until(listening(port), 30, "the stand-in viewer's port")
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        sink = ArmTraceSink(Target("connect", url=url), "arm", standard_wxai_v0(), meshes)
        try:
            approach = Trace(100.0)  # before the run: not streamed
            append_rows(approach, 20)
            sink.begin_run()
            first = Trace(100.0)
            append_rows(first, 40)
            second = Trace(100.0)  # the next segment: the same recording, after the first
            append_rows(second, 25)
            until(lambda: entity_rows(live, link_6) == 65, 30, "both segments' arm, live")
            sink.submit("hover", 65, lambda rec: None, None, rest=lambda rec: None)
        finally:
            sink.close()
        until(lambda: rows_per_signal(live).get("/signals/position") == 65, 30, "the run")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the stand-in's file has no footer yet
            reader = rerun_chunk.RrdReader(str(live))
            runs = [s for s in reader.recordings() if s.recording_id.startswith("arm/")]
            assert len(runs) == 1  # the approach never became a recording
            chunks = reader.stream(store=runs[0]).filter(content=link_6).to_chunks()
            ticks = sorted(
                t for c in chunks for t in c.to_record_batch().column("tick").to_pylist()
            )
        assert ticks == list(range(65))  # the second segment's ticks follow the first's
