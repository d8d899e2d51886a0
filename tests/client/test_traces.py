"""Traces written to an .rrd and read back with rerun's own API."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from client.loop import Trace
from client.traces import TraceSink
from protocol.wire import ErrorState

rerun_chunk = pytest.importorskip("rerun.chunk")


def fake_trace(n: int, offset: float) -> Trace:
    t = Trace(100.0)
    for k in range(n):
        t.t.append(k * 0.01)
        t.q.append(np.full(7, offset + k))
        t.qd.append(np.zeros(7))
        t.reference.append(np.full(7, 0.05))
        t.command.append(np.arange(7.0))
        t.rtt_ms.append(0.1)
        t.lateness_ms.append(0.0)
    t.error_state = ErrorState.NONE
    return t


def read_scalars(path: str, recording_id: str, entity: str) -> np.ndarray:
    reader = rerun_chunk.RrdReader(path)
    store = next(s for s in reader.recordings() if s.recording_id == recording_id)
    chunks = (
        reader.stream(store=store)
        .filter(content=entity, is_static=False, components="Scalars:scalars")
        .to_chunks()
    )
    table = pa.Table.from_batches([c.to_record_batch() for c in chunks]).sort_by("t")
    values = table.column("Scalars:scalars").combine_chunks()
    return values.flatten().to_numpy().reshape(len(table), -1)


def test_each_run_is_a_recording_with_every_sample(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "runs.rrd"
    sink = TraceSink(f"save:{path}", "test")
    sink.record("a", fake_trace(120, 0.0))
    sink.record("b", fake_trace(80, 1000.0))
    assert sink.close() == str(path)
    recordings = rerun_chunk.RrdReader(str(path)).recordings()
    ids = sorted(r.recording_id for r in recordings)
    assert len(ids) == 2 and ids[0].startswith("test/a/") and ids[1].startswith("test/b/")
    for rid, n, offset in ((ids[0], 120, 0.0), (ids[1], 80, 1000.0)):
        q = read_scalars(str(path), rid, "/signals/position")
        assert q.shape == (n, 7)
        assert q[0, 0] == offset and q[-1, 0] == offset + n - 1
        for entity in ("/signals/velocity", "/signals/reference", "/signals/command"):
            assert read_scalars(str(path), rid, entity).shape == (n, 7)
        assert read_scalars(str(path), rid, "/timing/rtt_ms").shape == (n, 1)


def test_a_run_in_an_unknown_framing_is_kept_whole_beside_the_target(
    tmp_path, monkeypatch, capsys
) -> None:  # type: ignore[no-untyped-def]
    import client.traces as traces

    def unknown(data: bytes) -> None:
        raise ValueError("not an RRD stream (another rerun version)")

    monkeypatch.setattr(traces, "split_stream", unknown)
    path = tmp_path / "runs.rrd"
    sink = TraceSink(f"save:{path}", "test")
    sink.record("a", fake_trace(40, 0.0))
    assert sink.close() is None and not path.exists()
    beside = tmp_path / "runs.a.rrd"
    assert f"kept as {beside}" in capsys.readouterr().err
    (store,) = rerun_chunk.RrdReader(str(beside)).recordings()
    assert read_scalars(str(beside), store.recording_id, "/signals/position").shape == (40, 7)


def test_an_mpc_run_carries_the_horizon_it_predicted_at_every_tick(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "mpc.rrd"
    sink = TraceSink(f"save:{path}", "test")
    trace = fake_trace(30, 0.0)
    horizon = np.array([[0.01 * (k + j) for j in range(6)] for k in range(30)])
    sink.record("mpc", trace, horizon=horizon)
    assert sink.close() == str(path)
    reader = rerun_chunk.RrdReader(str(path))
    (store,) = reader.recordings()
    chunks = (
        reader.stream(store=store)
        .filter(content="/horizon/predicted", is_static=False, components="LineStrips2D:strips")
        .to_chunks()
    )
    table = pa.Table.from_batches([c.to_record_batch() for c in chunks]).sort_by("tick")
    assert table.column("tick").to_pylist() == list(range(30))
    strips = table.column("LineStrips2D:strips").to_pylist()
    # Tick k's strip starts at x = k and spans the horizon; y is −% of the 0.05 rad step.
    first = np.array(strips[7][0])
    assert first.shape == (6, 2)
    assert first[:, 0].tolist() == [7.0, 8.0, 9.0, 10.0, 11.0, 12.0]
    assert first[:, 1] == pytest.approx(-100.0 / 0.05 * horizon[7], rel=1e-6)
