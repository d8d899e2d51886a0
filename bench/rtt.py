"""Round-trip overhead: what the emulator adds to a datagram's round trip, beside the floor.

One client (`client.driver.ArmDriver`: `send()` a position command, await `wait_output()`,
repeat) measures three servers of the same wire format, 113 B in and 185 B out:

* a bare asyncio UDP server (a `DatagramProtocol` answering every datagram with a fixed,
  valid 185 B output; a stub TCP server answers the handshake): the floor any Python server
  on this machine has, here in its own process as the emulator is;
* the emulator (one wxai arm, no impairment) answering at once (`--reply-delay-us 0`): the
  software path the core redesign was accepted on;
* the same emulator on its defaults, whose firmware reads a datagram no sooner than 50 µs after
  it arrived (`--reply-delay-us`, which the vendor's driver needs): every round trip is that
  much longer by design, so it is shown beside the others without a target;
* the public `trossen-arm-sim` (MuJoCo, threads), from its own venv `bench/.venv-sim`, on its
  own loopback address, when installed (`python3 -m venv bench/.venv-sim &&
  bench/.venv-sim/bin/pip install trossen-arm-sim==0.2.3`).

All three run for the whole benchmark, each on its own 127.0.0.x address, but only the one
being measured is running: the others are paused (SIGSTOP), so none takes CPU from another.
The measurement is split into rounds, each measuring every server in turn (order rotated), so
a change in the host's load meanwhile reaches all of them alike. A round trip is timed by
the client from just before `send()` to the reply's arrival in the driver's reader callback
(`Reception.received_s`), the same monotonic clock; after a server resumes, its first reply
and the 0.3 s after it are discarded (a resumed emulator first runs the ticks it missed).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
import time
from pathlib import Path
from typing import Any, cast

import numpy as np

from emulator.settings import REPLY_DELAY_US
from hostio.ports import free_loopbacks

from . import HostLoad, Options, Row, register
from .procs import Child, child, connect_holding, cpu_seconds, daemon, dist, fmt, ratio

SIM_VENV = Path(__file__).resolve().parent / ".venv-sim"
SIM_VERSION = "0.2.3"
WARMUP_S = 0.3
BLOCK_CAP = 200_000
TIMEOUT_S = 1.0
TARGET_P50 = 1.3
TARGET_P99 = 1.5
TARGET_CPU = 1.5
"""The emulator against the echo, as ratios: round trip p50 and p99, and server CPU per round
trip (what the core redesign was accepted on)."""
"""Addresses are searched from 127.0.0.63 on (tick_timing uses .61 and .62)."""

AT_ONCE = ("--reply-delay-us", "0")
NAMES = {
    "echo": "bare asyncio UDP server",
    "emulator": "emulator, --reply-delay-us 0",
    "emulator_default": "emulator, defaults (reply delay)",
    "sim": f"trossen-arm-sim {SIM_VERSION}",
}


# --- the floor: a bare asyncio UDP server -----------------------------------------------------


async def _echo_serve(ip: str) -> None:
    """UDP: every datagram answered with one fixed, valid robot output. TCP: the handshake and
    configuration writes answered (so the same driver connects), nothing else modelled."""
    from protocol.wire import (
        NUM_JOINTS,
        TCP_PORT,
        UDP_PORT,
        ErrorState,
        FirmwareVersion,
        FrameDecoder,
        HandshakeReply,
        HandshakeRequest,
        JointOutput,
        Model,
        RobotOutput,
        StatusReply,
        decode_tcp_request,
        encode_robot_output,
        encode_tcp_reply,
        frame,
        robot_output_size,
    )

    reply = encode_robot_output(
        RobotOutput(ErrorState.NONE, 1, 0, tuple(JointOutput() for _ in range(NUM_JOINTS)))
    )
    assert len(reply) == robot_output_size()

    class Echo(asyncio.DatagramProtocol):
        def connection_made(self, transport: asyncio.BaseTransport) -> None:
            # asyncio's selector transport is not a DatagramTransport subclass (3.11)
            self.transport = cast(asyncio.DatagramTransport, transport)

        def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
            self.transport.sendto(reply, addr)

    async def tcp(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        decoder = FrameDecoder()
        with contextlib.suppress(ConnectionError, OSError):
            while chunk := await reader.read(4096):
                for payload in decoder.feed(chunk):
                    request = decode_tcp_request(payload)
                    answer: Any = (
                        HandshakeReply(ErrorState.NONE, Model.WXAI_V0, FirmwareVersion(1, 11, 1))
                        if isinstance(request, HandshakeRequest)
                        else StatusReply(ErrorState.NONE)
                    )
                    writer.write(frame(encode_tcp_reply(answer)))
                await writer.drain()
        writer.close()

    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(Echo, local_addr=(ip, UDP_PORT))
    server = await asyncio.start_server(tcp, ip, TCP_PORT)
    stop = asyncio.Event()
    import signal

    loop.add_signal_handler(signal.SIGINT, stop.set)
    loop.add_signal_handler(signal.SIGTERM, stop.set)
    print("ready", flush=True)
    await stop.wait()
    server.close()
    transport.close()


# --- measuring ----------------------------------------------------------------------------


async def _block(driver: Any, hold: Any, seconds: float) -> tuple[list[float], int]:
    """Ping-pong for `seconds` (at least one round trip, at most BLOCK_CAP): RTTs (s) and
    timeouts."""
    from client.driver import ConnectionLost

    rtts: list[float] = []
    timeouts = 0
    end = time.monotonic() + seconds
    while len(rtts) < BLOCK_CAP and (not rtts or time.monotonic() < end):
        t0 = time.monotonic()
        driver.send(hold)
        try:
            reception = await driver.wait_output(TIMEOUT_S)
        except ConnectionLost:
            timeouts += 1
            driver.drain()
            if timeouts > 10:
                break
            continue
        rtts.append(reception.received_s - t0)
    return rtts, timeouts


def _sim_argv(ip: str, ws_port: int) -> list[str] | None:
    exe = SIM_VENV / "bin" / "trossen-arm-sim"
    if not exe.exists():
        return None
    return [str(exe), "--host", ip, "--ws-port", str(ws_port)]


async def _measure(opts: Options) -> tuple[list[Row], dict[str, Any]]:
    from .procs import free_port

    per_target_s = max(1.0, opts.seconds / 3.0)
    rounds = 3 if opts.quick else 5
    block_s = per_target_s / rounds
    echo_ip, emu_ip, sim_ip, default_ip = free_loopbacks(4)
    info: dict[str, Any] = {"rounds": rounds, "seconds_per_target": per_target_s}
    servers: dict[str, tuple[Child, Any, Any]] = {}
    skipped: dict[str, str] = {}
    async with contextlib.AsyncExitStack() as stack:
        echo = await stack.enter_async_context(
            child(
                "echo",
                [sys.executable, "-m", __name__, "--echo", echo_ip],
                lambda line: line == "ready",
            )
        )
        emu = await stack.enter_async_context(daemon([emu_ip], "wxai", AT_ONCE))
        emu_default = await stack.enter_async_context(daemon([default_ip], "wxai"))
        sim: Child | None = None
        argv = _sim_argv(sim_ip, free_port(sim_ip))
        if argv is None:
            skipped["sim"] = f"not installed ({SIM_VENV.name} missing; see bench/rtt.py)"
        else:
            try:
                sim = await stack.enter_async_context(
                    child("trossen-arm-sim", argv, lambda line: "Listening on" in line)
                )
            except RuntimeError as exc:
                skipped["sim"] = f"did not start: {str(exc).splitlines()[0]}"
        measured = [("echo", echo, echo_ip), ("emulator", emu.child, emu_ip)]
        measured.append(("emulator_default", emu_default.child, default_ip))
        if sim is not None:
            measured.append(("sim", sim, sim_ip))
        for name, proc, ip in measured:
            driver, hold = await connect_holding(ip)
            stack.push_async_callback(driver.close)
            servers[name] = (proc, driver, hold)
            proc.pause()
        samples: dict[str, list[float]] = {name: [] for name in servers}
        timeouts = dict.fromkeys(servers, 0)
        cpu = dict.fromkeys(servers, 0.0)
        busy = dict.fromkeys(servers, 0.0)
        names = list(servers)
        for r in range(rounds):
            for name in names[r % len(names) :] + names[: r % len(names)]:
                proc, driver, hold = servers[name]
                proc.resume()
                try:
                    # A resumed emulator first runs the ticks it missed while paused (one
                    # long callback): the first reply waits for that; then the warm-up.
                    await _block(driver, hold, 0.0)
                    await _block(driver, hold, WARMUP_S)
                    c0, t0 = cpu_seconds(proc.pid), time.monotonic()
                    rtts, lost = await _block(driver, hold, block_s)
                    cpu[name] += cpu_seconds(proc.pid) - c0
                    busy[name] += time.monotonic() - t0
                finally:
                    proc.pause()
                samples[name] += rtts
                timeouts[name] += lost
    rows: list[Row] = []
    for name in ("echo", "emulator", "emulator_default", "sim"):
        if name in skipped:
            rows.append(
                {"name": NAMES[name], "kind": "skipped", "target": name, "why": skipped[name]}
            )
            continue
        ms = np.array(samples[name]) * 1e3
        n = ms.size
        rows.append(
            {
                "name": NAMES[name],
                "kind": "rtt",
                "target": name,
                **dist(ms, "rtt_ms_"),
                "timeouts": timeouts[name],
                "round_trips_per_s": n / busy[name] if busy[name] else None,
                "server_cpu_us_per_rt": cpu[name] / n * 1e6 if n else None,
            }
        )
    return rows, info


def _ratio_row(name: str, num: Row, den: Row, targets: bool) -> Row:
    row: Row = {
        "name": name,
        "kind": "ratio",
        "p50": ratio(num.get("rtt_ms_p50"), den.get("rtt_ms_p50")),
        "p99": ratio(num.get("rtt_ms_p99"), den.get("rtt_ms_p99")),
        "cpu": ratio(num.get("server_cpu_us_per_rt"), den.get("server_cpu_us_per_rt")),
    }
    if targets and row["p50"] is not None and row["p99"] is not None:
        row["target_p50"], row["target_p99"] = TARGET_P50, TARGET_P99
        row["target_cpu"] = TARGET_CPU
        row["meets_target"] = bool(
            row["p50"] <= TARGET_P50
            and row["p99"] <= TARGET_P99
            and (row["cpu"] is None or row["cpu"] <= TARGET_CPU)
        )
    elif not targets and row["p50"] is not None and row["p99"] is not None:
        row["meets_target"] = bool(row["p50"] < 1.0 and row["p99"] < 1.0)
    return row


def run(opts: Options) -> list[Row]:
    host = HostLoad()
    rows, info = asyncio.run(_measure(opts))
    by = {r["target"]: r for r in rows if r["kind"] == "rtt"}
    out = list(rows)
    if "emulator" in by and "echo" in by:
        out.append(_ratio_row("ratio emulator/echo", by["emulator"], by["echo"], True))
    if "emulator_default" in by and "echo" in by:
        row = _ratio_row("ratio defaults/echo", by["emulator_default"], by["echo"], False)
        row.pop("meets_target", None)
        row["reply_delay_ms"] = REPLY_DELAY_US.default / 1e3
        row["p50_excess_ms"] = by["emulator_default"]["rtt_ms_p50"] - by["emulator"]["rtt_ms_p50"]
        out.append(row)
    if "emulator" in by and "sim" in by:
        out.append(_ratio_row("ratio emulator/trossen-arm-sim", by["emulator"], by["sim"], False))
    if "sim" in by and "echo" in by:
        floor = _ratio_row("ratio trossen-arm-sim/echo", by["sim"], by["echo"], False)
        floor.pop("meets_target", None)
        out.append(floor)
    out.append({"name": "info", "kind": "info", **info, "others_cpu_cores": host.others_cores()})
    return out


def render(rows: list[Row], opts: Options, machine: dict[str, Any]) -> str:
    info = next(r for r in rows if r["kind"] == "info")
    others = info.get("others_cpu_cores")
    lines = [
        f"round trip, ping-pong through ArmDriver, 113 B in / 185 B out; {info['rounds']} "
        f"interleaved rounds, {info['seconds_per_target']:g} s per server (others paused)",
        f"{'server':<37}{'p50 ms':>9}{'p99 ms':>9}{'max ms':>9}{'n':>8}  notes",
    ]
    for row in rows:
        if row["kind"] == "rtt":
            notes = [f"server CPU {row['server_cpu_us_per_rt']:.0f} µs/round trip"]
            if row["timeouts"]:
                notes.append(f"{row['timeouts']} timeouts")
            lines.append(
                f"{row['name']:<37}{fmt(row['rtt_ms_p50'], '9.3f', 9)}"
                f"{fmt(row['rtt_ms_p99'], '9.3f', 9)}{fmt(row['rtt_ms_max'], '9.3f', 9)}"
                f"{row['rtt_ms_n']:>8}  {'; '.join(notes)}"
            )
        elif row["kind"] == "skipped":
            lines.append(f"{row['name']:<37}{'skipped':>9}  {row['why']}")
        elif row["kind"] == "ratio":
            cells = "".join(
                f"{row[k]:8.2f}x" if row[k] is not None else f"{'-':>9}" for k in ("p50", "p99")
            )
            note = ""
            if "target_p50" in row:
                ok = "met" if row["meets_target"] else "NOT met"
                cpu = f"server CPU {row['cpu']:.2f}×; " if row.get("cpu") is not None else ""
                note = (
                    f"{'':>17}  {cpu}target p50 ≤ {TARGET_P50:g}×, p99 ≤ {TARGET_P99:g}×, "
                    f"CPU ≤ {TARGET_CPU:g}× {ok}"
                )
            elif "p50_excess_ms" in row:
                note = (
                    f"{'':>17}  p50 {row['p50_excess_ms']:.3f} ms above --reply-delay-us 0's, "
                    f"for a reply delay of {row['reply_delay_ms']:.3f} ms"
                )
            elif "meets_target" in row:
                ok = "met" if row["meets_target"] else "NOT met"
                note = f"{'':>17}  target below trossen-arm-sim's {ok}"
            lines.append(f"{row['name']:<37}{cells}{note}")
    if others is not None:
        lines.append(f"(the rest of the host used {others:.1f} cores meanwhile)")
    return "\n".join(lines)


register("rtt", render=render)(run)


def _main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--echo", required=True, metavar="IP", help="serve the bare floor on IP")
    args = p.parse_args()
    asyncio.run(_echo_serve(args.echo))


if __name__ == "__main__":
    _main()
