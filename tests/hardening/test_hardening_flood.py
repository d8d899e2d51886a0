"""Floods and spoofing at the real-time port while the lesson's host loop regulates the arm,
a second TCP client, oversized and slow-loris frames on the configuration and lab ports.

The flood here is short and moderate (5 000 datagrams/s, garbage and spoofed well-formed
commands); `python -m soak` floods at 20 000/s for 10 s and reports the same figures.
"""

from __future__ import annotations

import asyncio
import os
import statistics
import time
from typing import Any

import pytest

from client.driver import ArmDriver
from client.lab import LabClient
from emulator.io import tcp
from protocol.lab import pack
from protocol.wire import MAX_FRAME, ErrorState, frame
from soak.daemon import Emulator, load
from soak.flood import HOST_TICK_S, AttackResult, LegitClient, attack, second_client

RATE = 5_000
SECONDS = 3.5
STEPS = 80
RUNS = 3
"""Step responses per phase: the median of three is not moved by one run a loaded machine
disturbed."""


@pytest.fixture(scope="module")
def flood_results() -> dict[str, Any]:
    """One daemon, one legitimate client: undisturbed runs, then each flood, then a second
    TCP client trying to handshake."""
    from soak.daemon import launch, shutdown

    emu = launch("--plant", "double-integrator")
    try:
        return asyncio.run(_scenario(emu))
    finally:
        shutdown(emu)


async def _scenario(emu: Emulator) -> dict[str, Any]:
    async with LegitClient(emu, steps=STEPS) as client:
        undisturbed = await attack(client, "undisturbed", RUNS)
        endpoint = (await client.arm_status())["arms"][0]["endpoint"]
        flood = ["--ip", emu.ip, "--rate", str(RATE), "--seconds", str(SECONDS)]
        garbage = await attack(client, "garbage", RUNS, [*flood, "--kind", "garbage"])
        # The client's own port on another loopback address: the closest spoof short of raw
        # sockets (an exact source address and port can only be forged with raw sockets).
        spoofed = [
            "--kind",
            "wellformed",
            "--bind-ip",
            "127.0.0.254",
            "--bind-port",
            str(endpoint[1]),
        ]
        spoof = await attack(client, "spoofed well-formed", RUNS, [*flood, *spoofed])
        second = await second_client(client)
    return {"undisturbed": undisturbed, "garbage": garbage, "spoof": spoof, "second": second}


ATTACKS = ("garbage", "spoof")


@pytest.mark.parametrize("name", ATTACKS)
def test_no_datagram_from_a_stranger_reaches_the_firmware(
    flood_results: dict[str, Any], name: str
) -> None:
    result: AttackResult = flood_results[name]
    print(result.as_dict())
    assert result.flood is not None and result.flood["sent"] >= RATE * SECONDS * 0.9
    assert result.wrong_source_accepted == 0
    assert result.foreign_counted > 0
    assert result.firmware_rejected == 0 and result.udp_malformed == 0
    assert result.others_moved == 0.0, "a joint the client holds at zero effort moved"
    assert result.error_state == "none"
    assert all(r.error_state == "none" for r in result.runs)


@pytest.mark.parametrize("name", ATTACKS)
def test_settling_stays_within_one_host_tick(flood_results: dict[str, Any], name: str) -> None:
    base: AttackResult = flood_results["undisturbed"]
    result: AttackResult = flood_results[name]
    settles = [r.settle_s for r in base.runs]
    spread = max(settles) - min(settles)
    figures = f"{name}: {[r.settle_s for r in result.runs]} vs undisturbed {settles}"
    busy, cpus = os.getloadavg()[0], os.cpu_count() or 1
    if busy > cpus:
        pytest.skip(
            f"{figures}; the machine is oversubscribed (load {busy:.1f} on {cpus} CPUs), so "
            "realtime timing says more about other jobs than about the flood (python -m soak "
            "reports it with the load)"
        )
    if spread > HOST_TICK_S + 1e-9:
        pytest.skip(
            f"the undisturbed loop itself varies by {spread:.2f} s ({settles}; load {base.load}):"
            " the one-tick criterion cannot be measured on this machine now"
        )
    lost = result.legit_sent - result.endpoint_datagrams
    assert result.settle_s is not None, f"never settled under the {name} flood; {lost} lost"
    delta = abs(result.settle_s - statistics.median(settles))
    assert delta <= HOST_TICK_S + 1e-9, (
        f"{name}: settle {[r.settle_s for r in result.runs]} vs undisturbed {settles}; the "
        f"kernel dropped {lost} of the client's {result.legit_sent} datagrams; load {result.load}; "
        f"runs {[r.__dict__ for r in result.runs]}; undisturbed {[r.__dict__ for r in base.runs]}"
    )


def test_a_second_tcp_client_is_refused(flood_results: dict[str, Any]) -> None:
    second = flood_results["second"]
    print(second)
    # The daemon accepts and closes at once; the driver sees EOF or a reset (see the report).
    assert second["outcome"].startswith(("refused: ConnectionLost", "refused: ConnectionReset"))
    assert second["tcp_refused"] == 1
    assert second["endpoint_kept"]
    assert second["first_client_settle_s"] < 1.0


# --- the configuration port: oversized and slow-loris frames -------------------------------------


async def _closed_within(reader: asyncio.StreamReader, seconds: float) -> float | None:
    """Seconds until the daemon closes (EOF or reset), or None if it stays open."""
    t0 = time.monotonic()
    try:
        data = await asyncio.wait_for(reader.read(65536), seconds)
    except asyncio.TimeoutError:
        return None
    except ConnectionResetError:
        return time.monotonic() - t0
    return time.monotonic() - t0 if data == b"" else None


async def test_an_oversized_length_prefix_ends_the_connection(emulator: Any) -> None:
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        arm = daemon.arms[0]
        for prefix in (MAX_FRAME + 1, 0xFFFF):
            reader, writer = await asyncio.open_connection(arm.ip, 50001)
            writer.write(prefix.to_bytes(2, "little") + bytes(64))
            assert await _closed_within(reader, 2.0) is not None, f"prefix {prefix} kept open"
            writer.close()
        assert arm.counters.tcp_malformed == 2
        # The largest frame allowed is answered (with the error state), and the stream goes on.
        reader, writer = await asyncio.open_connection(arm.ip, 50001)
        writer.write(frame(b"\x02\x0b" + bytes(MAX_FRAME - 2)))
        reply = await asyncio.wait_for(reader.readexactly(3), 2.0)
        assert reply == frame(bytes([ErrorState.NONE]))
        writer.close()
        await writer.wait_closed()
        await asyncio.sleep(0.05)
        driver = ArmDriver(arm.ip)
        await driver.connect()
        await driver.close()


async def test_a_stalled_frame_is_closed_after_the_bound(
    emulator: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`SLOW_FRAME_S` (10 s, not configurable; patched to 0.3 s here, the soak measures the
    real one): a frame whose bytes stop coming ends the connection and frees the one slot."""
    monkeypatch.setattr(tcp, "SLOW_FRAME_S", 0.3)
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        ip = daemon.arms[0].ip
        reader, writer = await asyncio.open_connection(ip, 50001)
        writer.write(b"\x40\x00\x02")  # a 64-byte frame, 1 byte of it
        elapsed = await _closed_within(reader, 3.0)
        assert elapsed is not None and 0.2 <= elapsed <= 1.5, elapsed
        writer.close()
        driver = ArmDriver(ip)
        await driver.connect()  # the slot is free again
        await driver.close()


# --- the lab port ------------------------------------------------------------------------------


async def test_a_lab_message_over_one_mebibyte_is_refused(emulator: Any) -> None:
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        host, port = daemon.lab_address
        reader, writer = await asyncio.open_connection(host, port)
        writer.write(pack({"op": "status", "id": 1, "pad": bytes(900_000)}))
        async with LabClient(host, port) as lab:  # a big-but-legal message is answered
            assert (await lab.status())["ok"]
        big = await asyncio.wait_for(reader.read(65536), 5.0)
        assert b"ok" in big
        writer.close()

        reader, writer = await asyncio.open_connection(host, port)
        writer.write(b"\xc6" + (2 << 20).to_bytes(4, "big") + bytes(1_200_000))
        reply = await asyncio.wait_for(reader.read(65536), 5.0)
        assert b"larger than 1048576 bytes" in reply
        assert await _closed_within(reader, 3.0) is not None
        writer.close()


async def test_idle_and_partial_lab_connections_do_not_starve_the_lab(emulator: Any) -> None:
    """There is no bound on a lab message's time (only on its size): 100 connections holding
    a partial message stay open, and the lab and the arm keep serving."""
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        host, port = daemon.lab_address
        held = []
        for _ in range(100):
            _reader, writer = await asyncio.open_connection(host, port)
            writer.write(b"\x82\xa2op")  # a map of two entries, cut short
            held.append(writer)
        t0 = time.monotonic()
        async with LabClient(host, port) as lab:
            status = await asyncio.wait_for(lab.status(), 2.0)
        assert status["ok"] and time.monotonic() - t0 < 2.0
        driver = ArmDriver(daemon.arms[0].ip)
        await driver.connect()
        await driver.close()
        for writer in held:
            writer.close()
        print(
            f"100 partial lab connections held; status in {time.monotonic() - t0:.3f} s; {load()}"
        )
