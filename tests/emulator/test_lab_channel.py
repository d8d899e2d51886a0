"""The lab control plane over its socket: status, timing windows, subscriptions, robustness,
the token, arm selection, payload and reset (in-process daemons, virtual clock unless said)."""

from __future__ import annotations

import asyncio
import contextlib
import socket
from typing import Any

import msgpack
import numpy as np
import pytest
from lockstep import Lockstep, efforts, positions

from client.driver import ArmDriver
from client.lab import LabClient, LabError
from emulator.config import TOKEN_ENV, ConfigError, load
from emulator.core.timing import LoopTiming
from harness.inprocess import address, daemon
from hostio.ports import free_port
from protocol.compat import timeout
from protocol.lab import MAX_LAB_MESSAGE
from protocol.wire import Mode

VIRTUAL = ("--plant", "double-integrator", "--clock", "virtual")


async def exchange(address: tuple[str, int], data: bytes, replies: int = 1) -> list[Any]:
    """Send raw bytes on a fresh connection; the first `replies` replies (fewer on EOF)."""
    reader, writer = await asyncio.open_connection(*address)
    unpacker = msgpack.Unpacker(raw=False, strict_map_key=False)
    out: list[Any] = []
    try:
        writer.write(data)
        async with timeout(5.0):
            await writer.drain()
            while len(out) < replies and (chunk := await reader.read(65536)):
                unpacker.feed(chunk)
                out += list(unpacker)
    finally:
        writer.close()
        with contextlib.suppress(ConnectionError):
            await writer.wait_closed()
    return out


def pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


async def serving(address: tuple[str, int]) -> bool:
    (reply,) = await exchange(address, pack({"op": "status"}))
    return bool(reply["ok"])


# --- status -------------------------------------------------------------------------------------


async def test_status_shows_mode_errors_ticks_datagrams_and_impairment() -> None:
    async with daemon(*VIRTUAL, "--downlink-loss-pct", "1") as d, LabClient(*address(d)) as lab:
        driver = ArmDriver(d.arms[0].ip)
        await driver.connect()
        try:
            await driver.set_modes((Mode.EFFORT,) * 7)
            await Lockstep(driver, lab).run(efforts({0: 1.0}), 0.1)
            status = await lab.status()
        finally:
            await driver.close()
    assert status["clock"] == "virtual" and status["now_s"] == pytest.approx(0.1)
    (arm,) = status["arms"]
    assert arm["modes"] == ["effort"] * 7 and arm["effective_modes"] == ["effort"] * 7
    assert arm["error_state"] == "none" and arm["error_information"] == "No error"
    assert arm["firmware"]["ticks"] == 50 and arm["firmware"]["inputs"] == 10
    d = arm["datagrams"]
    assert d["in"] == 10 and d["out"] + d["dropped"] == 10
    assert set(d) >= {"in", "out", "dropped", "delayed", "duplicated", "rejected", "send_failed"}
    assert arm["downlink"]["impairment"]["loss_pct"] == 1.0
    assert arm["uplink"]["impairment"]["loss_pct"] == 0.0
    assert arm["watchdog"] == {"action": "hold", "timeout_ms": 100.0}
    assert arm["faults"]["free_spin"] == [] and arm["faults"]["stuck"] == []
    timing = status["timing"]
    assert timing["ticks"] == timing["window_ticks"] == timing["wakeups"] == 50
    assert timing["missed"] == timing["window_missed"] == 0 and timing["window_complete"]


async def test_timing_reset_starts_a_new_window() -> None:
    async with daemon(*VIRTUAL) as d, LabClient(*address(d)) as lab:
        await lab.advance(0.1)
        phase = await lab.timing_reset()
        assert phase["ticks"] == phase["samples"] == 50 and phase["since_s"] == 0.0
        await lab.advance(0.02)
        status = await lab.status()
        assert status["timing"]["ticks"] == status["timing"]["samples"] == 10
        assert status["timing"]["since_s"] == pytest.approx(0.1)
        assert status["timing"]["elapsed_s"] == pytest.approx(0.02)
        assert status["timing_reset"] is False


def test_loop_timing_counts_and_percentiles_cover_the_same_window() -> None:
    timing = LoopTiming(window=4)
    for lateness, missed in [(0.001, 0), (0.002, 1), (0.0, 0), (0.004, 2), (0.0, 0), (0.0, 0)]:
        timing.record(lateness, missed)
    s = timing.summary()
    assert (s["ticks"], s["missed"], s["wakeups"]) == (9, 3, 6)
    assert (s["samples"], s["window_ticks"], s["window_missed"]) == (4, 6, 2)
    assert not s["window_complete"] and s["lateness_ms_max"] == pytest.approx(4.0)
    assert s["stall_ms_max"] == pytest.approx(4.0 + 2 * 2.0), "2 missed ticks of 2 ms + 4 ms"
    late, missed = timing.recent(2)
    assert late.tolist() == [0.0, 0.0] and missed.tolist() == [0, 0]
    timing.reset(now=5.0)
    s = timing.summary(now=6.0)
    assert (s["ticks"], s["samples"], s["since_s"], s["elapsed_s"]) == (0, 0, 5.0, 1.0)


# --- subscriptions --------------------------------------------------------------------------------


async def test_ticks_topic_streams_the_loop_timing_of_each_interval() -> None:
    async with daemon(*VIRTUAL) as d, LabClient(*address(d)) as lab:
        await lab.subscribe(100.0, ["ticks"])
        await lab.advance(0.1)
        samples = lab.drain_events("ticks")
    assert len(samples) == 10
    assert {s["wakeups"] for s in samples[1:]} == {5} and {s["ticks"] for s in samples[1:]} == {5}
    # A sample at t covers the wake-ups since the previous sample, up to (not including) t's.
    assert samples[0]["t"] == 0.0 and samples[0]["wakeups"] == 0
    assert sum(s["ticks"] for s in samples) == round(samples[-1]["t"] * 500) == 45
    assert all(s["missed"] == 0 and s["lateness_ms_max"] == 0.0 for s in samples[1:])


async def test_ticks_topic_in_realtime() -> None:
    async with daemon("--plant", "double-integrator") as d, LabClient(*address(d)) as lab:
        await lab.subscribe(50.0, ["ticks"])
        samples = [await lab.next_event("ticks", timeout_s=2.0) for _ in range(6)]
    later = samples[1:]
    print("realtime ticks topic:", [(s["ticks"], round(s["lateness_ms_p99"], 3)) for s in later])
    assert all(8 <= s["ticks"] <= 12 for s in later), "about 10 ticks per 20 ms sample"
    assert all(0.0 <= s["lateness_ms_p50"] <= s["lateness_ms_max"] for s in later)


async def test_joints_topic_streams_ground_truth_per_arm_at_the_rate() -> None:
    async with daemon(*VIRTUAL, arms=2) as d:
        ips = [a.ip for a in d.arms]
        async with LabClient(*address(d)) as lab:
            await lab.subscribe(100.0, ["joints"])
            await lab.advance(0.1)
            samples = lab.drain_events("joints")
            await lab.subscribe(1000.0, ["joints"], arm=ips[1])  # faster than the loop
            await lab.advance(0.01)
            fast = lab.drain_events("joints")
    assert [sum(s["arm"] == i for s in samples) for i in (0, 1)] == [10, 10]
    sample = samples[-1]
    for key in ("q", "qd", "effort", "rotor_temperature", "driver_temperature", "modes"):
        assert len(sample[key]) == 7, key
    assert sample["lateness_s"] == 0.0 and sample["error_state"] == 0
    times = [s["t"] for s in samples if s["arm"] == 0]
    assert np.allclose(np.diff(times), 0.01)
    assert sum(s["arm"] == 1 for s in fast) == 5 + 1, "one per tick (+ the 100 Hz one)"


async def test_a_slow_subscriber_loses_samples_not_the_loop(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr("emulator.io.lab_server.SUBSCRIBER_BUFFER", 64 << 10)
    async with daemon(*VIRTUAL) as d, LabClient(*address(d)) as lab:
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.setblocking(False)
        await asyncio.get_running_loop().sock_connect(sock, address(d))
        reader, writer = await asyncio.open_connection(sock=sock)
        writer.write(pack({"op": "subscribe", "rate_hz": 1000, "topics": ["joints", "ticks"]}))
        await writer.drain()
        await reader.read(4096)  # the subscribe reply; then this client stops reading
        await lab.advance(4.0)  # 2000 ticks, 4000 samples: more than the buffers hold
        status = await lab.status()
        writer.close()
    assert status["arms"][0]["firmware"]["ticks"] == 2000
    (sub,) = status["subscriptions"]
    print(f"slow subscriber: {sub['dropped']} of 4000 samples dropped")
    assert sub["dropped"] > 1000 and sub["topics"] == ["joints", "ticks"]


# --- robustness and the token ------------------------------------------------------------------


async def test_lab_answers_bad_frames_and_keeps_serving() -> None:
    """Acceptance: malformed msgpack, an unknown op, a wrong type, an oversized frame."""
    async with daemon(*VIRTUAL) as d:
        lab_at = address(d)
        (reply,) = await exchange(lab_at, b"\xc1")  # a byte msgpack never uses
        assert reply["ok"] is False and "malformed msgpack" in reply["error"]
        assert await serving(lab_at)

        bad = [
            pack({"op": "explode", "id": 1}),
            pack({"op": "payload", "kg": "heavy", "id": 2}),
            pack([1, 2, 3]),
            pack({"op": "status", "id": 4}),
        ]
        unknown, wrong, not_a_map, fine = await exchange(lab_at, b"".join(bad), replies=4)
        assert unknown == {"ok": False, "id": 1, "error": unknown["error"]}
        assert "op: unknown operation 'explode'" in unknown["error"]
        assert (
            wrong["ok"] is False
            and wrong["id"] == 2
            and "kg: 'heavy'; expected a finite" in wrong["error"]
        )
        assert not_a_map["ok"] is False and "expected a map" in not_a_map["error"]
        assert fine["ok"] is True and fine["id"] == 4, "the same connection keeps serving"

        huge = pack({"op": "status", "blob": b"x" * (2 * MAX_LAB_MESSAGE)})
        (reply,) = await exchange(lab_at, huge)
        assert reply["ok"] is False and "larger than" in reply["error"]
        assert await serving(lab_at)

        (reply,) = await exchange(lab_at, pack({"op": "status"})[:-1] + b"\xc1")
        assert reply["ok"] is False
        first, error = await exchange(lab_at, pack({"op": "status", "id": 9}) + b"\xc1", 2)
        assert first["ok"] and first["id"] == 9, "a good request before the bad byte is answered"
        assert error["ok"] is False and "malformed msgpack" in error["error"]
        assert await serving(lab_at)


async def test_token_is_checked_on_every_request() -> None:
    async with daemon(*VIRTUAL, "--lab-token", "s3cret") as d:
        lab_at = address(d)
        requests = [
            {"op": "status", "id": 1},
            {"op": "status", "id": 2, "token": "wrong"},
            {"op": "status", "id": 3, "token": 12345},
            {"op": "status", "id": 4, "token": "s3cret"},
            {"op": "reset", "id": 5, "token": "s3cre"},
            {"op": "reset", "id": 6},
        ]
        replies = await exchange(lab_at, b"".join(map(pack, requests)), replies=6)
        assert [r["ok"] for r in replies] == [False, False, False, True, False, False]
        assert all("token" in r["error"] for r in replies if not r["ok"])
        (reply,) = await exchange(lab_at, pack(["not", "a", "map"]))
        assert reply["ok"] is False and "token" in reply["error"]
        async with LabClient(*lab_at, token="s3cret") as lab:
            assert (await lab.status())["arms"]
        async with LabClient(*lab_at, token="nope") as lab:
            with pytest.raises(LabError, match="token"):
                await lab.status()


def test_a_lab_off_loopback_needs_a_token(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    for host in ("0.0.0.0", "192.168.1.10", "::", "lab.example.com"):
        with pytest.raises(ConfigError, match="needs --lab-token"):
            load(["--lab-host", host])
        assert load(["--lab-host", host, "--lab-token", "t"]).lab_token == "t"
    for host in ("127.0.0.1", "127.0.0.9", "::1", "localhost"):
        assert load(["--lab-host", host]).lab_host == host
    assert load([]).lab_host == "127.0.0.1" and load([]).lab_token is None
    monkeypatch.setenv(TOKEN_ENV, "from-env")
    assert load(["--lab-host", "0.0.0.0"]).lab_token == "from-env"


# --- arm selection, watchdog, payload, reset -------------------------------------------------


async def test_requests_select_an_arm_by_index_or_address() -> None:
    async with daemon(*VIRTUAL, arms=2) as d:
        ips = [a.ip for a in d.arms]
        async with LabClient(*address(d)) as lab:
            by_ip = await lab.status(arm=ips[1])
            assert [a["ip"] for a in by_ip["arms"]] == [ips[1]] and by_ip["arms"][0]["index"] == 1
            assert [a["ip"] for a in (await lab.status())["arms"]] == list(ips)
            await lab.watchdog("error", 250.0, arm=1)
            arms = (await lab.status())["arms"]
            assert arms[0]["watchdog"]["action"] == "hold"
            assert arms[1]["watchdog"] == {"action": "error", "timeout_ms": 250.0}
            with pytest.raises(LabError, match="index 2 but 2 arm"):
                await lab.status(arm=2)
            with pytest.raises(LabError, match=r"no arm at '10\.9\.9\.9'"):
                await lab.reset(arm="10.9.9.9")
            with pytest.raises(LabError, match="double-integrator plant has no payload"):
                await lab.payload(1.0)


async def test_payload_is_physics_the_controller_does_not_know() -> None:
    """Gravity compensation (external effort 0) holds the arm without payload; a 1.5 kg
    payload set through the lab makes it sag."""
    async with (
        daemon("--clock", "virtual", "--payload-kg", "0") as d,
        LabClient(*address(d)) as lab,
    ):
        driver = ArmDriver(d.arms[0].ip)
        await driver.connect()
        try:
            await driver.set_modes((Mode.EXTERNAL_EFFORT,) * 7)
            step = Lockstep(driver, lab)
            zero = efforts({}, Mode.EXTERNAL_EFFORT)
            sag = []
            for kg in (0.0, 1.5):
                assert (await lab.payload(kg))["payload_kg"] == kg
                q0 = positions(await step.output(zero))
                await step.run(zero, 0.3)
                sag.append(float(np.abs(positions(await step.output(zero)) - q0).max()))
        finally:
            await driver.close()
    print(f"payload: max |dq| over 0.3 s: 0 kg {sag[0]:.4f} rad, 1.5 kg {sag[1]:.4f} rad")
    assert sag[0] < 1e-3 and sag[1] > 0.05


async def test_reset_clears_faults_and_errors_and_brings_the_arm_to_rest() -> None:
    async with daemon(*VIRTUAL) as d, LabClient(*address(d)) as lab:
        driver = ArmDriver(d.arms[0].ip)
        await driver.connect()
        try:
            await driver.set_modes((Mode.EFFORT,) * 7)
            step = Lockstep(driver, lab)
            await step.run(efforts({0: 2.0}), 0.2)
            await lab.fault("stuck", joint=1)
            await lab.fault("free_spin", joint=2)
            await lab.advance(0.01)
            before = (await lab.status())["arms"][0]
            await lab.reset()
            after = (await lab.status())["arms"][0]
        finally:
            await driver.close()
    assert before["error_state"] == "joint_disabled_unexpectedly" and before["positions"][0] > 0
    assert after["error_state"] == "none" and after["positions"] == [0.0] * 7
    assert after["faults"]["stuck"] == [] and after["faults"]["free_spin"] == []
    assert after["modes"] == ["idle"] * 7


async def test_no_lab_serves_only_the_controller_ports() -> None:
    """`--no-lab`: like a real arm, nothing answers on the lab port; the controller serves."""
    lab_port = free_port()
    async with daemon("--no-lab", "--lab-port", str(lab_port), "--clock", "virtual") as d:
        assert d.lab_address is None
        with pytest.raises(OSError):
            await asyncio.open_connection("127.0.0.1", lab_port)
        driver = ArmDriver(d.arms[0].ip)
        await driver.connect()
        await driver.close()
