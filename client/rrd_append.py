"""One .rrd file that grows a recording at a time, so a full disk costs only the run in hand.

rerun's file sink writes one recording and ends it with a footer (an index of its chunks); a
second recording can only join that file through `rerun rrd merge`, which rewrites it and so
needs room for a second copy. An RRD stream *without* a footer is a stream header followed by
framed messages, and every message names its recording, so recordings can follow one another
in one stream: each run is encoded in memory, its framing checked, and its messages appended
to the file (cut back to the old length if the write fails). `finish()` asks rerun to add the
index when the experiment ends, where there is room; without it the file is still complete,
and readers fall back to a scan.

Framing, as rerun-sdk 0.41 writes it: a 12-byte stream header (`RRF2`, the version, the
encoding options), then messages of a little-endian u64 kind, a u64 payload length and the
payload. Kind 0 ends the stream; it carries the footer's manifest and is followed by a fixed
trailer.
"""

from __future__ import annotations

import contextlib
import os
import struct
import subprocess
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

MAGIC = b"RRF2"
STREAM_HEADER_BYTES = 12
MESSAGE_HEADER = struct.Struct("<QQ")
END_OF_STREAM = 0
INDEX_TIMEOUT_S = 120.0
"""How long `finish()` lets rerun rewrite the file before it keeps the index-free one."""


@dataclass(frozen=True)
class RrdStream:
    """An encoded recording: its stream header and its messages up to (not including) the end."""

    header: bytes
    body: bytes


def split_stream(data: bytes) -> RrdStream:
    """The header and footer-free messages of one encoded RRD stream (ValueError if malformed)."""
    if len(data) < STREAM_HEADER_BYTES or not data.startswith(MAGIC):
        raise ValueError(f"not an RRD stream (starts {data[:STREAM_HEADER_BYTES].hex()})")
    at = STREAM_HEADER_BYTES
    while at < len(data):
        if at + MESSAGE_HEADER.size > len(data):
            raise ValueError(f"RRD message header cut short at byte {at} of {len(data)}")
        kind, length = MESSAGE_HEADER.unpack_from(data, at)
        if kind == END_OF_STREAM:
            break
        end = at + MESSAGE_HEADER.size + length
        if end > len(data):
            left = len(data) - at
            raise ValueError(f"RRD message at byte {at} claims {length} bytes; {left} left")
        at = end
    return RrdStream(data[:STREAM_HEADER_BYTES], data[STREAM_HEADER_BYTES:at])


def encode(rec: Any, log: Callable[[Any], None]) -> bytes:
    """What `log(rec)` records, as the bytes of one RRD stream (rerun writes no file)."""
    stream = rec.binary_stream()
    log(rec)
    rec.flush()
    data = stream.read(flush=True) or b""
    rec.disconnect()
    return data + (stream.read(flush=False) or b"")


class AppendedRrd:
    """The `save:` target: runs appended as they end; the file never holds half a run."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.runs = 0
        """Recordings in the file (this process's; an earlier file is replaced by the first)."""
        self._header: bytes | None = None

    def append(self, stream: RrdStream) -> None:
        """Add one recording; on any failure the file is as it was, and the error is raised."""
        if self._header is None:
            write_whole(self.path, stream.header + stream.body)
            self._header = stream.header
        else:
            if stream.header != self._header:
                theirs, ours = stream.header.hex(), self._header.hex()
                raise ValueError(f"stream header {theirs} differs from the file's {ours}")
            _append_or_restore(self.path, stream.body)
        self.runs += 1

    def finish(self) -> str | None:
        """Rewrite the file with rerun's index (footer) if there is room; None, or why not.

        The rewrite goes beside the file and is renamed over it only once rerun reads every
        recording back from it, so a failure leaves the complete, index-free file in place.
        """
        if self.runs == 0:
            return None
        partial = self.path.with_name(self.path.name + ".indexed")
        try:
            subprocess.run(
                [*rerun_cli(), "rrd", "merge", str(self.path), "-o", str(partial)],
                check=True,
                capture_output=True,
                timeout=INDEX_TIMEOUT_S,
            )
            if recording_ids(partial) != recording_ids(self.path):
                raise OSError("the indexed copy does not hold every recording")
            os.replace(partial, self.path)
            return None
        except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
            with contextlib.suppress(OSError):
                partial.unlink()
            return _why(exc)


def _why(exc: Exception) -> str:
    """One line: rerun's last line of stderr for a failed merge, else the error itself."""
    if isinstance(exc, subprocess.CalledProcessError):
        lines = (exc.stderr or b"").decode(errors="replace").strip().splitlines()
        return lines[-1] if lines else f"rerun rrd merge exited {exc.returncode}"
    return str(exc)


def write_whole(path: Path, data: bytes) -> None:
    """`path` holds `data` whole, or is left as it was: written beside it, then renamed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    try:
        with open(partial, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(partial, path)
    except BaseException:
        with contextlib.suppress(OSError):
            partial.unlink()
        raise


def _append_or_restore(path: Path, body: bytes) -> None:
    """Write `body` at the end of `path`, or cut the file back to its old length and raise.

    Raw `os.write`, not a buffered file: a short write or ENOSPC is seen here, with the old
    length at hand, and no buffer is left to be flushed later into a half-written tail.
    """
    fd = os.open(path, os.O_WRONLY)
    try:
        size = os.lseek(fd, 0, os.SEEK_END)
        try:
            view = memoryview(body)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        except BaseException:
            os.ftruncate(fd, size)  # frees what was written: needs no space
            raise
    finally:
        os.close(fd)


def recording_ids(path: Path) -> list[str]:
    """The recording ids rerun reads from `path`, sorted (an index-free file is scanned)."""
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer/manifest ... falls back to a scan"
        return sorted(r.recording_id for r in RrdReader(str(path)).recordings())


def rerun_cli() -> list[str]:
    exe = Path(sys.executable).with_name("rerun")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "rerun"]
