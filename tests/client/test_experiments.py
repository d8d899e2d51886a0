"""The `augmented`, `latency` and `bryson` experiments, run by the CLI over UDP in virtual time."""

from __future__ import annotations

import asyncio
import io
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest

from client.__main__ import main as client_main
from client.experiments.latency import histogram, implications
from client.experiments.progress import Progress
from client.lab import LabClient
from hostio.ports import free_port
from protocol.lab import ImpairmentSpec

rerun_chunk = pytest.importorskip("rerun.chunk")

Emulator = Callable[..., Any]
"""The conftest fixture: `async with emulator(*flags) as daemon`."""
VIRTUAL = ("--plant", "double-integrator", "--clock", "virtual")
FLOAT32_ATOL = 1e-7
"""Positions cross the wire as float32: one ulp at 0.05 rad is 3.7e-9, so a few dozen ulps."""


def target(daemon: Any) -> list[str]:
    host, (lab_host, lab_port) = daemon.arms[0].ip, daemon.lab_address
    return ["--host", host, "--lab-host", lab_host, "--lab-port", str(lab_port)]


async def cli(*argv: str) -> float:
    """Run the CLI on its own event loop (a thread), so this loop keeps serving the daemon."""
    start = time.monotonic()
    await asyncio.to_thread(client_main, list(argv))
    return time.monotonic() - start


def positions(folder: Path, run: str) -> np.ndarray:
    """Joint 0's recorded positions in the file of the run named `run`, in tick order."""
    (path,) = folder.glob(f"augmented-*-{run.replace('/', '_').replace('=', '_')}.rrd")
    reader = rerun_chunk.RrdReader(str(path))
    (store,) = reader.recordings()
    chunks = (
        reader.stream(store=store)
        .filter(content="/signals/position", is_static=False, components="Scalars:scalars")
        .to_chunks()
    )
    table = pa.Table.from_batches([c.to_record_batch() for c in chunks]).sort_by("tick")
    values = table.column("Scalars:scalars").combine_chunks()
    return values.flatten().to_numpy().reshape(len(table), -1)[:, 0]


async def test_augmented_settles_where_naive_diverges(emulator: Emulator, tmp_path: Path) -> None:
    out, rrd = tmp_path / "augmented.json", tmp_path / "augmented"
    async with emulator(*VIRTUAL) as daemon:
        await cli("augmented", "--delay-ms", "80", *target(daemon), "--json", str(out),
                  "--save", str(rrd))  # fmt: skip
    result = json.loads(out.read_text())
    d = result["delay_ticks"]
    assert d == 8
    assert result["naive"]["diverged"] and result["naive"]["settle_s"] is None
    augmented, undelayed = result["augmented"], result["undelayed"]
    assert not augmented["diverged"]
    assert round(undelayed["settle_s"], 2) == 0.52
    assert round(augmented["settle_s"], 2) == 0.60  # the undelayed 0.52 s, 80 ms later
    assert round(augmented["peak_u"], 1) == 7.3

    # From the traces, not the experiment's own figures: hold for d ticks, then the undelayed
    # trajectory, tick for tick.
    q_aug = positions(rrd, "augmented/delay=80ms")
    q_und = positions(rrd, "undelayed/delay=0ms")
    assert len(q_aug) == len(q_und) == 300
    np.testing.assert_allclose(q_aug[: d + 1], q_und[0], rtol=0, atol=FLOAT32_ATOL)
    np.testing.assert_allclose(q_aug[d:], q_und[:-d], rtol=0, atol=FLOAT32_ATOL)
    assert np.abs(q_und[d] - q_und[0]) > 1e-4  # the shift is visible: the step moved by then


async def test_latency_reports_the_virtual_round_trip(emulator: Emulator, tmp_path: Path) -> None:
    out = tmp_path / "latency.json"
    async with emulator(*VIRTUAL) as daemon:
        async with LabClient(*daemon.lab_address) as lab:
            await lab.set_impairment(ImpairmentSpec(delay_ms=20.0), "both")
        await cli("latency", "--seconds", "2", *target(daemon), "--json", str(out))
    result = json.loads(out.read_text())
    assert result["sent"] == result["received"] == result["samples"] == 200
    assert result["loss_pct"] == 0.0
    for key in ("mean", "p50", "p99", "max"):
        assert result["rtt_ms"][key] == pytest.approx(40.0, abs=1e-6)
    implied = result["implies"]
    assert implied["tau_basis"] == "p99"
    assert implied["phase_lost_deg"] == pytest.approx(360 * implied["crossover_hz"] * 0.040)
    assert implied["largest_safe_gain_set"]["R"] == 0.015625  # 60 ms > 40 ms > 30 ms


async def test_latency_in_realtime_measures_wall_clock(emulator: Emulator, tmp_path: Path) -> None:
    out = tmp_path / "latency.json"
    async with emulator("--plant", "double-integrator") as daemon:
        await cli("latency", "--clock", "realtime", "--seconds", "1", *target(daemon),
                  "--json", str(out))  # fmt: skip
    result = json.loads(out.read_text())
    assert result["clock"] == "realtime"
    assert result["sent"] + result["deadline_misses"] == 100  # a late tick skips, never bunches
    assert result["samples"] == result["received"] == result["sent"]
    assert 0.0 < result["rtt_ms"]["p50"] < 50.0  # loopback, shared with this test's daemon


async def test_bryson_shows_the_design_and_the_checkpoints(
    emulator: Emulator, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "bryson.json"
    async with emulator(*VIRTUAL) as daemon:
        await cli("bryson", *target(daemon), "--json", str(out))
    result = json.loads(out.read_text())
    np.testing.assert_allclose(result["Q"], [[400.0, 0.0], [0.0, 1.0]])  # 1/0.05² in floats
    assert result["R"] == [[0.015625]]
    assert tuple(round(k, 1) for k in result["K"]) == (145.1, 18.5)
    assert round(result["wn_rad_s"], 1) == 12.6 and round(result["zeta"], 2) == 0.77
    assert result["critical_delay_ms_analytic"] == 60
    assert round(result["step"]["settle_s"], 2) == 0.52
    assert round(result["step"]["peak_u"], 1) == 7.3
    table = capsys.readouterr().out
    scaled = result["checkpoints"]["scaled_QR"]
    assert f"{scaled['K'][0]:.9f}" in table and f"{scaled['K_scaled'][0]:.9f}" in table
    for fact in ("= 72°", "= 90°", "appears at 12 Hz"):
        assert fact in table


async def test_rerun_connect_to_nobody_does_not_stall(emulator: Emulator, tmp_path: Path) -> None:
    dead = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    async with emulator(*VIRTUAL) as daemon:
        # The baseline imports rerun and writes traces too: only the 5 s blocks would differ.
        saved = await cli("augmented", *target(daemon), "--save", str(tmp_path / "a"))
        out = tmp_path / "dead.json"
        connected = await cli("augmented", *target(daemon), "--connect", "--url", dead,
                              "--json", str(out))  # fmt: skip
    result = json.loads(out.read_text())
    assert len(result["rerun_dropped"]) == 3  # every run, each without rerun's 5 s block
    assert connected < saved + 1.0, (saved, connected)


def test_progress_bar_only_on_a_terminal() -> None:
    shown, hidden = io.StringIO(), io.StringIO()
    for stream, enabled in ((shown, True), (hidden, False)):
        bar = Progress(4, enabled, stream)
        for label in ("a", "b", "c"):
            bar(label)
        bar.finish()
    assert "[" in shown.getvalue() and "2/4" in shown.getvalue() and " c" in shown.getvalue()
    assert hidden.getvalue() == ""
    assert Progress.auto(3, io.StringIO()).enabled is False  # a pipe or file is no terminal


def test_latency_implications_pick_the_largest_safe_gain() -> None:
    assert implications(0.0, 100.0, "p99")["largest_safe_gain_set"]["R"] == 0.0009765625
    assert implications(100.0, 100.0, "p99")["largest_safe_gain_set"]["R"] == 0.25
    assert implications(130.0, 100.0, "p99")["largest_safe_gain_set"] is None
    phase = implications(100.0, 100.0, "p99")["phase_lost_deg"]
    assert phase == pytest.approx(72.0, abs=0.5)  # the lesson's 2 Hz loop through 100 ms
    assert histogram(np.array([40.0, 40.0, 41.0])) == {"values_ms": [40.0, 41.0], "counts": [2, 1]}
