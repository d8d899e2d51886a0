"""`python -m client mpc` in virtual time on the double integrator, asserted from its JSON;
and the actuator limit it relies on (the controller clips effort at the configured limit)."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest

from client.__main__ import main as client_main
from client.driver import ArmDriver
from client.lab import LabClient
from protocol.wire import ConfigurationAddress, JointInput, Mode, RobotInput

rerun_chunk = pytest.importorskip("rerun.chunk")

ROW_KEYS = {
    "controller",
    "delay_ms",
    "settle_s",
    "peak_u",
    "at_bound",
    "violations",
    "solve_ms",
    "deadline_misses",
}


async def test_effort_command_beyond_the_configured_limit_is_clipped(emulator) -> None:  # type: ignore[no-untyped-def]
    """effort_max = 8 through the joint-limits configuration; a command of 25 accelerates the
    double integrator at 8 rad/s² (the plant's true state, from the lab's ground truth)."""
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        lab_host, lab_port = daemon.lab_address
        async with LabClient(lab_host, lab_port) as lab, ArmDriver(daemon.arms[0].ip) as driver:
            await driver.clear_error()
            await driver.set_effort_max(0, 8.0)
            limits = await driver.get(ConfigurationAddress.JOINT_LIMITS)
            assert limits[0].effort_max == 8.0
            await driver.set_modes((Mode.EFFORT,) * 7)
            await lab.subscribe(100.0, ["joints"])
            command = RobotInput(
                (JointInput.effort_command(25.0),) + (JointInput.effort_command(0.0),) * 6
            )
            samples = []
            for _ in range(6):
                driver.send(command)
                await lab.advance(0.0, expect_inputs=driver.stats.sent)
                await lab.advance(0.01)
                samples.append(await lab.next_event("joints"))
            efforts = [s["effort"][0] for s in samples[1:]]
            assert efforts == pytest.approx([8.0] * len(efforts))
            qd = np.array([s["qd"][0] for s in samples[1:]])
            t = np.array([s["t"] for s in samples[1:]])
            assert np.diff(qd) / np.diff(t) == pytest.approx(8.0, rel=1e-6)
            assert samples[-1]["error_state"] == 0  # clipped, not an effort-limit error


@pytest.mark.slow
async def test_mpc_experiment_in_virtual_time(emulator, tmp_path) -> None:  # type: ignore[no-untyped-def]
    out, rrd = tmp_path / "mpc.json", tmp_path / "mpc"
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        host, (lab_host, lab_port) = daemon.arms[0].ip, daemon.lab_address
        # The CLI owns its event loop; run it in a thread so this loop keeps serving the daemon.
        code = await asyncio.to_thread(
            client_main,
            [
                "mpc",
                "--host",
                host,
                "--lab-host",
                lab_host,
                "--lab-port",
                str(lab_port),
                "--json",
                str(out),
                "--save",
                str(rrd),
                "--no-progress",
            ],
        )
    result = json.loads(out.read_text())
    assert code == 0 and all(c["passed"] for c in result["checks"]), result["checks"]
    assert result["u_max"] == 8.0
    for r in result["rows"] + result["large_step"]["rows"]:
        assert set(r) == ROW_KEYS
        assert set(r["solve_ms"]) == {"p50", "p99", "max"}
        assert r["deadline_misses"] == 0  # lockstep: the host never misses a tick
        assert r["solve_ms"]["p50"] > 0
    rows = {(r["controller"], r["delay_ms"]): r for r in result["rows"]}
    clipped, bryson, mpc = rows["lqr aggressive", 0], rows["lqr bryson", 0], rows["mpc", 0]

    # The lesson's rows: the aggressive gain asks 25.2 rad/s², the actuator gives 8.
    assert round(clipped["peak_u"], 1) == 25.2
    assert clipped["violations"] == clipped["at_bound"] > 0
    assert bryson["at_bound"] == 0 and bryson["settle_s"] == pytest.approx(0.52)
    # MPC never commands outside the budget, and uses it; on this small step the clipped LQR
    # is already the constrained optimum (the bound is released before the braking), so the
    # two settle on the same tick.
    assert mpc["violations"] == 0 and mpc["peak_u"] <= 8.0
    assert mpc["at_bound"] == clipped["at_bound"] == 5
    assert mpc["settle_s"] == pytest.approx(0.26) and clipped["settle_s"] == pytest.approx(0.26)
    # With the bound in the problem MPC may take a cost no LQR could use against this actuator:
    # the fast cost's plan is the time-optimal bang-bang (2·sqrt(0.05/8) = 0.16 s), faster than
    # the clipped aggressive LQR, with no overshoot; the same cost as a clipped LQR gain asks
    # 118 rad/s², overshoots 7 mrad and settles no sooner than the aggressive one.
    fast, fast_lqr = rows["mpc fast", 0], rows["lqr fast", 0]
    assert fast["violations"] == 0 and fast["peak_u"] <= 8.0
    assert fast["settle_s"] == pytest.approx(0.16)
    assert fast["settle_s"] < clipped["settle_s"] - 0.05
    assert round(fast_lqr["peak_u"]) == 118 and fast_lqr["violations"] == fast_lqr["at_bound"]
    assert fast_lqr["settle_s"] >= clipped["settle_s"]
    # A step whose braking reaches the bound: the clipped loop overshoots, MPC brakes in time.
    big = {r["controller"]: r for r in result["large_step"]["rows"]}
    assert big["mpc"]["violations"] == 0 and big["mpc"]["peak_u"] <= 8.0
    assert big["mpc"]["settle_s"] == pytest.approx(0.59)
    assert big["lqr aggressive"]["settle_s"] == pytest.approx(0.83)

    for delay in (40.0, 80.0):
        aug = rows["mpc augmented", delay]
        assert aug["violations"] == 0 and aug["peak_u"] <= 8.0
        # The undelayed MPC response, d ticks late (the cost weights only the plant state).
        assert aug["settle_s"] == pytest.approx(mpc["settle_s"] + delay / 1e3)
        assert rows["lqr augmented", delay]["settle_s"] is not None
    assert rows["lqr naive", 40.0]["settle_s"] is not None
    assert rows["lqr naive", 80.0]["settle_s"] is None  # beyond the Bryson gain's 60 ms

    over = {(o["controller"], o["delay_ms"], o["step_rad"]): o for o in result["overshoot"]}
    for o in over.values():
        if o["predicted_rad"] is not None:  # MPC: no overshoot beyond what it predicted
            assert o["overshoot_rad"] <= o["predicted_rad"] + 1e-6
    assert over["mpc", 0.0, 0.5]["overshoot_rad"] < 0.02
    assert over["mpc fast", 0.0, 0.05]["overshoot_rad"] < 1e-6
    assert over["lqr fast", 0.0, 0.05]["overshoot_rad"] > 5e-3
    assert over["lqr aggressive", 0.0, 0.5]["overshoot_rad"] > 0.1

    sweep = result["horizon_sweep"]
    errors = [r["rel_err"] for r in sweep["rows"]]
    assert errors == sorted(errors, reverse=True)
    assert sweep["matches_from_N"] == 34

    # The traces: every run, and for each MPC run the horizon it predicted at every tick.
    # One file per run, named after it: mpc-<n>-<run, slugged>.rrd.
    files = {f.stem.split("-", 2)[2].split("_delay_")[0]: f for f in rrd.glob("*.rrd")}
    assert len(list(rrd.glob("*.rrd"))) == len(result["rows"]) + 2
    for name, predicted in (("mpc_step_0.05", True), ("lqr_aggressive_step_0.05", False)):
        reader = rerun_chunk.RrdReader(str(files[name]))
        chunks = reader.stream().filter(content="/horizon/predicted", is_static=False).to_chunks()
        assert sum(c.num_rows for c in chunks) == (300 if predicted else 0)
