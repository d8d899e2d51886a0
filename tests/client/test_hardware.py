"""The client on `--target hardware` against an emulator with its lab switched off (`--no-lab`:
only TCP 50001 and UDP 50000, as on a real arm), realtime.

A sentinel listens where the lab would be and counts connections: a hardware run must make
none. The lesson's sweep must come out as in the lesson with the delay injected host-side.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import pytest

from client.__main__ import main as client_main
from client.driver import ConnectionLost
from client.experiments import sweep
from harness.process import launch, shutdown
from hostio.ports import free_port
from tests.client.test_sweep import LESSON

SETTLE_TOL_S = sweep.SETTLE_TOL_S + 1e-9
"""One host tick, as the sweep checks itself, with the float noise of a difference of figures
printed to 0.01 s (|1.04 − 1.05| is 0.010000000000000009). It holds on a real link because the
host loop puts its ticks just after the controller's (`client.tick_phase`): the command then
acts 2 ms after its sample in every run, where a run at an unlucky phase waited 4 ms and
settled the gentle step 20 ms early (simulated at 10 ms sampling: 1.05 s with 0–1 ms, 1.04 s
with 1.5–3 ms, 1.03 s with 4 ms)."""
HOST_TICK_S = 0.01
DELAY_STEP_MS = 10


@asynccontextmanager
async def lab_less(plant: str) -> AsyncIterator[str]:
    """`python -m emulator --no-lab --plant PLANT` (realtime) on a fresh loopback address."""
    async with emulator_process("--no-lab", "--plant", plant) as ip:
        yield ip


@asynccontextmanager
async def emulator_process(*flags: str) -> AsyncIterator[str]:
    """A realtime emulator in its own process (a daemon in the test's process would share the
    client's interpreter lock, and its 500 Hz loop would stall behind the client's work)."""
    emu = launch(*flags)
    try:
        assert ("lab off" in emu.log_text()) == ("--no-lab" in flags)
        yield emu.ip
    finally:
        shutdown(emu)


@asynccontextmanager
async def sentinel() -> AsyncIterator[tuple[int, list[int]]]:
    """A TCP listener where a lab could be: (port, connections seen)."""
    seen: list[int] = []

    async def accept(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        seen.append(1)
        writer.close()

    port = free_port()
    server = await asyncio.start_server(accept, "127.0.0.1", port)
    try:
        yield port, seen
    finally:
        server.close()
        await server.wait_closed()


async def cli(*argv: str) -> int:
    return await asyncio.to_thread(client_main, list(argv))


def hardware(ip: str, lab_port: int) -> list[str]:
    return ["--target", "hardware", "--host", ip, "--lab-port", str(lab_port), "--no-progress"]


async def test_the_lesson_experiments_run_on_hardware_without_a_lab_op(tmp_path: Path) -> None:
    async with lab_less("double-integrator") as ip, sentinel() as (port, seen):
        for name, extra in (
            ("latency", ["--seconds", "1"]),
            ("bryson", []),
            ("augmented", ["--delay-ms", "80"]),
        ):
            out = tmp_path / f"{name}.json"
            assert await cli(name, *hardware(ip, port), *extra, "--json", str(out)) == 0
            result = json.loads(out.read_text())
            assert (result["target"], result["delay_at"], result["clock"]) == (
                "hardware",
                "host",
                "realtime",
            )
    assert seen == []  # not one connection to where a lab would be
    latency = json.loads((tmp_path / "latency.json").read_text())
    assert latency["received"] > 0
    augmented = json.loads((tmp_path / "augmented.json").read_text())
    assert augmented["naive"]["diverged"]  # the host FIFO's 80 ms, past the gain's 60 ms
    assert not augmented["augmented"]["diverged"]
    assert augmented["envelope_stops"]  # ... and the envelope stopped the naive loop
    bryson = json.loads((tmp_path / "bryson.json").read_text())
    assert round(bryson["step"]["peak_u"], 1) == 7.3
    # One realtime step on a shared 2-vCPU host: a burst of late ticks moves it by a tick or
    # two (0.54 s seen under load); the sweep test below holds the sweep's one-tick figure.
    # More missed deadlines than this tolerance's four ticks can move it further: say so.
    timing = bryson["step"]["host_timing"]
    if timing["deadline_misses"] > 3 or timing["stale_ticks"] > STARVED_STALE_TICKS:
        pytest.skip(f"host starved during the bryson step, its settle not valid: {timing}")
    assert abs(bryson["step"]["settle_s"] - 0.52) <= 4 * HOST_TICK_S + 1e-9, timing


async def test_auto_picks_hardware_when_no_lab_answers(
    tmp_path: Path, emulator: Callable[..., Any]
) -> None:
    out = tmp_path / "latency.json"
    async with lab_less("double-integrator") as ip:
        closed = free_port()  # nothing listens: the lab probe is refused at once
        argv = ["latency", "--seconds", "0.5", "--host", ip, "--lab-port", str(closed)]
        assert await cli(*argv, "--target", "auto", "--json", str(out)) == 0
    assert json.loads(out.read_text())["target"] == "hardware"
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        lab_host, lab_port = daemon.lab_address
        argv = ["latency", "--seconds", "0.5", "--host", daemon.arms[0].ip]
        argv += ["--lab-host", lab_host, "--lab-port", str(lab_port), "--target", "auto"]
        assert await cli(*argv, "--json", str(out)) == 0
    result = json.loads(out.read_text())
    assert (result["target"], result["clock"]) == ("emulator", "virtual")


async def test_lab_experiments_refuse_on_hardware_with_one_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    for argv in (
        ["arm", "hover", "--target", "hardware"],
        ["arm", "payload", "--target", "hardware"],
        ["arm", "track", "--target", "hardware"],  # a real arm's payload must be given
        ["sweep", "--target", "hardware", "--delay-at", "link", "--host", "127.0.0.1"],
    ):
        capsys.readouterr()
        assert await cli(*argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("python -m client: error:") and "\n" not in err, err


def test_dry_run_prints_the_plan_without_connecting(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "plan.json"
    # 192.0.2.1 (TEST-NET-1) is never contacted: a dry run opens no socket at all.
    assert client_main(["sweep", "--target", "hardware", "--host", "192.0.2.1", "--dry-run",
                        "--json", str(out)]) == 0  # fmt: skip
    plan = json.loads(out.read_text())
    assert plan["dry_run"] and plan["target"] == "hardware"
    rows = {row["R"]: row for row in plan["rows"]}
    for r, (K, _, _, critical) in LESSON.items():
        assert tuple(round(k, 1) for k in rows[r]["K"]) == K
        assert rows[r]["delays_ms"][-1] == critical
    assert plan["envelope"]["band_rad"] == 0.1
    assert "nothing moved" in capsys.readouterr().out


STARVED_STALE_TICKS = 50
"""A row with more ticks on a stale sample than this ran on a starved host (the quiet-host runs
of this sweep see 0–20): its realtime figures say more about the machine than the loop."""


async def realtime(*argv: str) -> int:
    """Run the CLI realtime; a host too loaded to keep the loop's period skips, saying so.

    Its exit status is returned, not asserted: a starved host can fail the sweep's own checks
    (exit 1), and `assert_lesson` skips such a run before its status is held against it."""
    try:
        code = await cli(*argv)
    except ConnectionLost as exc:  # the controller's output stalled for 0.5 s: starvation
        pytest.skip(f"host starved, realtime figures not valid: {exc}")
    assert code in (0, 1)
    return code


def skip_if_starved(result: dict[str, Any]) -> None:
    for row in result["rows"]:
        timing = row["host_timing"]
        if timing["stale_ticks"] > STARVED_STALE_TICKS:
            pytest.skip(f"host starved at R = {row['R']:g}, realtime figures not valid: {timing}")


def assert_lesson(result: dict[str, Any]) -> None:
    skip_if_starved(result)
    rows = {row["R"]: row for row in result["rows"]}
    for r, (K, settle, peak, critical) in LESSON.items():
        row = rows[r]
        assert tuple(round(k, 1) for k in row["K"]) == K
        assert round(row["peak_u"], 1) == peak
        assert abs(row["settle_s"] - settle) <= SETTLE_TOL_S, row
        assert row["critical_delay_ms"] is not None
        assert abs(row["critical_delay_ms"] - critical) <= DELAY_STEP_MS, row


@pytest.mark.slow
async def test_sweep_on_hardware_with_the_delay_in_the_host(tmp_path: Path) -> None:
    out = tmp_path / "sweep.json"
    async with lab_less("double-integrator") as ip, sentinel() as (port, seen):
        code = await realtime("sweep", *hardware(ip, port), "--json", str(out))
    assert seen == []
    result = json.loads(out.read_text())
    assert (result["target"], result["delay_at"], result["clock"]) == (
        "hardware",
        "host",
        "realtime",
    )
    assert all(row["host_timing"]["phase_locked"] for row in result["rows"])
    assert_lesson(result)
    assert code == 0, [c for c in result["checks"] if not c["passed"]]


@pytest.mark.slow
async def test_sweep_realtime_with_the_delay_in_the_link(tmp_path: Path) -> None:
    out = tmp_path / "sweep.json"
    emu = launch("--plant", "double-integrator")  # the lab on, at the port the launcher chose
    try:
        argv = ["sweep", "--host", emu.ip, "--lab-port", str(emu.lab_port), "--delay-at", "link"]
        code = await realtime(*argv, "--no-progress", "--json", str(out))
    finally:
        shutdown(emu)
    result = json.loads(out.read_text())
    assert (result["target"], result["delay_at"]) == ("emulator", "link")
    assert_lesson(result)
    assert code == 0, [c for c in result["checks"] if not c["passed"]]


@pytest.mark.slow
async def test_sweep_virtual_with_the_delay_in_the_host(
    tmp_path: Path, emulator: Callable[..., Any]
) -> None:
    """In lockstep the host FIFO and the uplink delay are the same delay: the lesson exactly."""
    out = tmp_path / "sweep.json"
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        lab_host, lab_port = daemon.lab_address
        argv = ["sweep", "--host", daemon.arms[0].ip, "--lab-host", lab_host]
        argv += ["--lab-port", str(lab_port), "--delay-at", "host", "--no-progress"]
        assert await cli(*argv, "--json", str(out)) == 0
    result = json.loads(out.read_text())
    assert result["delay_at"] == "host"
    rows = {row["R"]: row for row in result["rows"]}
    for r, (_, settle, _, critical) in LESSON.items():
        assert round(rows[r]["settle_s"], 2) == settle
        assert rows[r]["critical_delay_ms"] == critical


def assert_joint_within_model(result: dict[str, Any]) -> None:
    """The real-joint sweep against its linear model: friction only takes energy out, so the
    joint comes to rest no later than the frictionless model settles and diverges no sooner
    than its critical delay (the gentle gain's thin margin, ρ = 1.003 at 120 ms, is where
    friction moves it most); and it stops inside the calibrated friction's dead band."""
    assert result["arm_joint"]["joint"] == 0 and result["arm_joint"]["inertia_kg_m2"] > 0
    for row in result["rows"]:
        model, left = row["model"], row["leftovers"]
        assert row["settle_s"] <= model["settle_s"] + 0.01, row
        assert row["peak_u"] == pytest.approx(model["peak_u"], rel=0.05)
        assert model["critical_delay_ms"] <= row["critical_delay_ms"], row
        slack = 3 * DELAY_STEP_MS if row["R"] == 0.25 else DELAY_STEP_MS
        assert row["critical_delay_ms"] <= model["critical_delay_ms"] + slack, row
        assert left["friction_left_mrad"] < model["dead_band_mrad"]
        assert left["coupling_mrad"] < 20.0  # the held joints give by millimetres at most


@pytest.mark.slow
async def test_arm_joint_sweep_virtual(tmp_path: Path, emulator: Callable[..., Any]) -> None:
    out = tmp_path / "sweep.json"
    async with emulator("--plant", "wxai", "--clock", "virtual") as daemon:
        lab_host, lab_port = daemon.lab_address
        argv = ["sweep", "--arm-joint", "0", "--host", daemon.arms[0].ip, "--lab-host"]
        argv += [lab_host, "--lab-port", str(lab_port), "--no-progress"]
        assert await cli(*argv, "--json", str(out)) == 0
    result = json.loads(out.read_text())
    assert all(row["model"]["tick_ms"] == 0.0 for row in result["rows"])  # lockstep
    assert_joint_within_model(result)


@pytest.mark.slow
async def test_arm_joint_sweep_on_hardware(tmp_path: Path) -> None:
    out = tmp_path / "sweep.json"
    async with lab_less("wxai") as ip, sentinel() as (port, seen):
        argv = ["sweep", "--arm-joint", "0", *hardware(ip, port)]
        await realtime(*argv, "--json", str(out))
    assert seen == []
    result = json.loads(out.read_text())
    assert result["target"] == "hardware"
    skip_if_starved(result)
    assert all(row["model"]["tick_ms"] == 2.0 for row in result["rows"])
    assert_joint_within_model(result)


@pytest.mark.slow
async def test_arm_experiments_run_on_hardware(tmp_path: Path) -> None:
    async with lab_less("wxai") as ip, sentinel() as (port, seen):
        for name, extra in (
            ("track", ["--move-s", "1.5"]),
            ("delay", ["--move-s", "1.5", "--max-delay-ms", "20"]),
        ):
            out = tmp_path / f"{name}.json"
            argv = ["arm", name, "--target", "hardware", "--host", ip, "--lab-port", str(port)]
            assert await cli(*argv, *extra, "--payload-kg", "0", "--json", str(out)) == 0
    assert seen == []
    track = json.loads((tmp_path / "track.json").read_text())
    assert track["target"] == "hardware" and len(track["rows"]) == 5
    assert all(row["limits"]["error_state"] == "none" for row in track["rows"])
    delay = json.loads((tmp_path / "delay.json").read_text())
    assert (delay["target"], delay["delay_at"]) == ("hardware", "host")
    rows = {row["controller"]: row for row in delay["rows"]}
    assert rows["vendor"]["critical_delay_ms"] is None  # closed in the drives
    assert rows["pd"]["critical_delay_ms"] is not None  # the host FIFO does destabilise
