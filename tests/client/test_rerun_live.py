"""Live rerun targets: a served stream reaches a viewer started after the run; `connect` delivers.

The viewer is rerun's headless stand-in, `rerun --save FILE [URL]`, which writes what it
receives (facts sheet §3); the file has no footer while it runs, so it is read as a stream.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import socket
import subprocess
import sys
from collections.abc import AsyncIterator, Callable
from functools import partial
from pathlib import Path
from typing import Any

import pytest
from test_rerun_stream import rerun_cli, rows_per_signal  # tests/client is on the path

from client.experiments.session import HOLD_S
from client.trace_views import GROUPS
from harness.process import wait_until_async
from hostio.ports import free_port

rerun_chunk = pytest.importorskip("rerun.chunk")

Emulator = Callable[..., Any]
"""The conftest fixture: `async with emulator(*flags) as daemon`."""
VIRTUAL = ("--plant", "double-integrator", "--clock", "virtual")
TICKS = 300
"""The bryson experiment's one step response: 3 s at 100 Hz."""
HOLD_TICKS = round(HOLD_S * 100)
"""The session's closing hold, streamed as a recording of its own (not kept by the experiment)."""

until = partial(wait_until_async, interval=0.05)
"""Polls what another process writes (no event crosses the process boundary); a file
read every 50 ms is often enough."""


def target(daemon: Any) -> list[str]:
    host, (lab_host, lab_port) = daemon.arms[0].ip, daemon.lab_address
    return ["--host", host, "--lab-host", lab_host, "--lab-port", str(lab_port)]


def complete(path: Path, ticks: int = TICKS) -> bool:
    """Every group holds `ticks` rows (the viewer writes them as they arrive, chunk by chunk)."""
    counts = rows_per_signal(path)
    return all(counts.get(f"/signals/{group}", 0) >= ticks for group in GROUPS)


@contextlib.asynccontextmanager
async def stand_in(*args: str) -> AsyncIterator[subprocess.Popen[bytes]]:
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
            await asyncio.to_thread(proc.wait, 10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)


async def test_served_history_reaches_a_viewer_started_after_the_run(
    emulator: Emulator, tmp_path: Path
) -> None:
    port = free_port()
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    pulled = tmp_path / "pulled.rrd"
    async with emulator(*VIRTUAL) as daemon:
        cli = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "client", "bryson", *target(daemon), "--serve", "--url", url,
            stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE,
        )  # fmt: skip
        assert cli.stderr is not None
        try:  # status lines ("rerun: serving ...", "traces: ...") go to stderr, the table to stdout
            while not (line := await asyncio.wait_for(cli.stderr.readline(), 60)).startswith(
                b"traces:"
            ):
                assert line, "the experiment ended without reporting its traces"
            assert url.encode() in line
            # The run is over and logged; only now does a viewer appear.
            async with stand_in("--save", str(pulled), "--port", str(free_port()), url):
                await until(
                    lambda: complete(pulled, TICKS + HOLD_TICKS),
                    30,
                    "the history in the late viewer",
                )
        finally:
            if cli.returncode is None:
                cli.send_signal(signal.SIGINT)
            rc = await asyncio.wait_for(cli.wait(), 10)
    assert rc == 0
    # The step's ticks and the hold's, each once: the history holds neither more nor less.
    assert rows_per_signal(pulled)["/signals/position"] == TICKS + HOLD_TICKS


async def test_connect_delivers_to_a_listening_viewer(emulator: Emulator, tmp_path: Path) -> None:
    port = free_port()
    live = tmp_path / "live.rrd"

    def listening() -> bool:
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", port)) == 0

    async with stand_in("--save", str(live), "--port", str(port)):
        await until(listening, 30, "the stand-in viewer's port")
        async with emulator(*VIRTUAL) as daemon:
            await asyncio.to_thread(
                _cli,
                [
                    "bryson",
                    *target(daemon),
                    "--connect",
                    "--url",
                    f"rerun+http://127.0.0.1:{port}/proxy",
                ],
            )
        await until(lambda: complete(live), 30, "the run in the viewer")


def _cli(argv: list[str]) -> None:
    from client.__main__ import main

    main(argv)
