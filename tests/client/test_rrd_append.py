"""The append-only .rrd target: whole recordings or nothing, an index when there is room."""

from __future__ import annotations

import errno
import os
import uuid
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from client.rrd_append import (  # noqa: E402
    STREAM_HEADER_BYTES,
    AppendedRrd,
    encode,
    recording_ids,
    split_stream,
)


def run_bytes(name: str, rows: int = 50) -> bytes:
    rec = rr.RecordingStream("rrd-append-test", recording_id=f"{name}/{uuid.uuid4().hex[:6]}")
    rec.set_log_time_enabled(False)

    def log(rec: Any) -> None:
        rec.send_columns(
            "/q",
            indexes=[rr.TimeColumn("t", duration=np.arange(rows) * 0.01)],
            columns=rr.Scalars.columns(scalars=np.arange(rows, dtype=float)),
        )

    return encode(rec, log)


def rows(path: Path) -> dict[str, int]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = RrdReader(str(path))
        return {
            s.recording_id.split("/")[0]: sum(
                c.num_rows
                for c in reader.stream(store=s).filter(content="/q", is_static=False).to_chunks()
            )
            for s in reader.recordings()
        }


def test_split_keeps_every_message_and_drops_the_footer() -> None:
    data = run_bytes("a")
    stream = split_stream(data)
    assert stream.header == data[:STREAM_HEADER_BYTES] and stream.header.startswith(b"RRF2")
    assert 0 < len(stream.body) < len(data) - STREAM_HEADER_BYTES  # the footer was there


def test_recordings_appended_one_after_another_are_all_read_back(tmp_path: Path) -> None:
    target = AppendedRrd(tmp_path / "runs.rrd")
    for name, n in (("a", 50), ("b", 70), ("c", 90)):
        target.append(split_stream(run_bytes(name, n)))
    assert rows(target.path) == {"a": 50, "b": 70, "c": 90}
    assert target.finish() is None
    reader = RrdReader(str(target.path))
    store = reader.store(store=reader.recordings()[0])  # indexed now: random access works
    assert "/q" in store.schema().entity_paths()
    assert rows(target.path) == {"a": 50, "b": 70, "c": 90}


def test_a_failed_append_leaves_the_file_as_it_was(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = AppendedRrd(tmp_path / "runs.rrd")
    target.append(split_stream(run_bytes("a")))
    before = target.path.read_bytes()
    real_write = os.write
    calls = 0

    def fill_up(fd: int, data: Any) -> int:  # half a write lands, then the disk is full
        nonlocal calls
        calls += 1
        if calls == 1:
            return real_write(fd, bytes(data)[: len(data) // 2])
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "write", fill_up)
    with pytest.raises(OSError, match="No space left"):
        target.append(split_stream(run_bytes("b")))
    monkeypatch.undo()
    assert target.path.read_bytes() == before
    assert target.runs == 1
    target.append(split_stream(run_bytes("c")))  # space again: the next run lands
    assert rows(target.path) == {"a": 50, "c": 50}


def test_the_first_run_replaces_an_earlier_file_and_leaves_no_partial(tmp_path: Path) -> None:
    path = tmp_path / "runs.rrd"
    path.write_bytes(b"an earlier invocation's file")
    AppendedRrd(path).append(split_stream(run_bytes("a")))
    assert rows(path) == {"a": 50}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs.rrd"]


def test_a_stream_of_another_format_is_refused(tmp_path: Path) -> None:
    target = AppendedRrd(tmp_path / "runs.rrd")
    target.append(split_stream(run_bytes("a")))
    other = split_stream(run_bytes("b"))
    changed = type(other)(other.header[:4] + b"\xff" * 8, other.body)
    with pytest.raises(ValueError, match="stream header"):
        target.append(changed)
    assert recording_ids(target.path)[0].startswith("a/") and target.runs == 1


def test_finish_without_room_keeps_the_index_free_file(tmp_path: Path) -> None:
    target = AppendedRrd(tmp_path / "runs.rrd")
    target.append(split_stream(run_bytes("a")))
    before = target.path.read_bytes()
    (tmp_path / "runs.rrd.indexed").mkdir()  # the rewrite cannot be written
    why = target.finish()
    assert why is not None and why
    assert target.path.read_bytes() == before


@given(st.binary(max_size=200))
def test_arbitrary_bytes_split_or_raise_value_error(data: bytes) -> None:
    try:
        stream = split_stream(b"RRF2" + data)
    except ValueError:
        return
    assert len(stream.header) + len(stream.body) <= len(data) + 4
