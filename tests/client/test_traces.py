"""Traces written to an .rrd and read back with rerun's own API."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from client.loop import Trace
from client.rerun_args import Target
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


def read_scalars(path: str, entity: str) -> np.ndarray:
    reader = rerun_chunk.RrdReader(path)
    (store,) = reader.recordings()
    chunks = (
        reader.stream(store=store)
        .filter(content=entity, is_static=False, components="Scalars:scalars")
        .to_chunks()
    )
    table = pa.Table.from_batches([c.to_record_batch() for c in chunks]).sort_by("t")
    values = table.column("Scalars:scalars").combine_chunks()
    return values.flatten().to_numpy().reshape(len(table), -1)


def test_each_run_is_a_whole_file_with_every_sample(tmp_path) -> None:  # type: ignore[no-untyped-def]
    sink = TraceSink(Target.save(tmp_path), "test")
    sink.record("a", fake_trace(120, 0.0))
    sink.record("b", fake_trace(80, 1000.0))
    assert sink.close() == str(tmp_path)
    files = sorted(tmp_path.iterdir())
    assert [f.name for f in files] == ["test-001-a.rrd", "test-002-b.rrd"]  # no partial left
    for path, n, offset in ((files[0], 120, 0.0), (files[1], 80, 1000.0)):
        rerun_chunk.RrdReader(str(path)).store()  # the footer is there: the file is whole
        q = read_scalars(str(path), "/signals/position")
        assert q.shape == (n, 7)
        assert q[0, 0] == offset and q[-1, 0] == offset + n - 1
        for entity in ("/signals/velocity", "/signals/reference", "/signals/command"):
            assert read_scalars(str(path), entity).shape == (n, 7)
        assert read_scalars(str(path), "/timing/rtt_ms").shape == (n, 1)


def test_a_run_the_disk_cannot_hold_is_lost_alone(tmp_path, monkeypatch, capsys) -> None:  # type: ignore[no-untyped-def]
    import client.traces as traces

    checked: list[str] = []
    real = traces._check_whole

    def full_on_the_second(path):  # type: ignore[no-untyped-def]
        checked.append(path.name)
        if len(checked) == 2:
            raise OSError(28, "No space left on device")
        real(path)

    monkeypatch.setattr(traces, "_check_whole", full_on_the_second)
    sink = TraceSink(Target.save(tmp_path), "test")
    for name in ("a", "b", "c"):
        sink.record(name, fake_trace(40, 0.0))
    sink.close()
    assert sink.saved == ["a", "c"]
    assert sorted(f.name for f in tmp_path.iterdir()) == ["test-001-a.rrd", "test-003-c.rrd"]
    assert "run 'b' not saved" in capsys.readouterr().err


def test_an_mpc_run_carries_the_horizon_it_predicted_at_every_tick(tmp_path) -> None:  # type: ignore[no-untyped-def]
    sink = TraceSink(Target.save(tmp_path), "test")
    trace = fake_trace(30, 0.0)
    horizon = np.array([[0.01 * (k + j) for j in range(6)] for k in range(30)])
    sink.record("mpc", trace, horizon=horizon)
    assert sink.close() == str(tmp_path)
    reader = rerun_chunk.RrdReader(str(tmp_path / "test-001-mpc.rrd"))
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
