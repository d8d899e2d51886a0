"""Faults and restarts: a client killed mid-move, the emulator killed and restarted, the lab's
token and bind-address rules, and the disk filling up while traces are written.

Each scenario returns a plain dict of what was observed; the tests and the soak table assert
and print from it. Only loopback addresses carry traffic; `--lab-host 0.0.0.0` is bound only
with a token and is then spoken to over 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import itertools
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from client.driver import ArmDriver
from client.experiments.metrics import settling_time
from client.joint_control import JointStateFeedback
from client.lab import LabClient
from client.loop import HostLoop
from client.rerun_args import Target
from client.traces import TraceSink
from hostio.ports import free_loopback, free_port
from protocol.wire import Mode

from .daemon import (
    REPO,
    Emulator,
    kill,
    lab_call,
    launch,
    respawn,
    shutdown,
    started,
    status,
    wait_until,
)
from .reconnect import ResilientHold

# --- a client killed mid-move ------------------------------------------------------------------


def _arm(emu: Emulator) -> dict[str, Any]:
    return dict(status(emu)["arms"][0])


def _readline(proc: subprocess.Popen[bytes], timeout_s: float) -> bytes:
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    if not ready:
        raise TimeoutError(f"client process said nothing within {timeout_s:g} s")
    return proc.stdout.readline()


def client_killed(
    driver: str = "armdriver",
    watchdog: str = "hold",
    watchdog_ms: float = 100.0,
    freeze_s: float = 0.6,
) -> dict[str, Any]:
    """A client process moves joint 0 (velocity mode); it is frozen (SIGSTOP: TCP stays up,
    inputs stop) and then killed (SIGKILL: the kernel closes its TCP connection)."""
    emu = launch(
        "--plant", "double-integrator", "--watchdog", watchdog, "--watchdog-ms", str(watchdog_ms)
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "soak.client_proc", "--ip", emu.ip, "--driver", driver],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    out: dict[str, Any] = {"driver": driver, "watchdog": watchdog, "watchdog_ms": watchdog_ms}
    try:
        _readline(proc, 30.0)
        a = _arm(emu)
        time.sleep(0.3)
        b = _arm(emu)
        out["moving_rad_s"] = (b["positions"][0] - a["positions"][0]) / 0.3
        proc.send_signal(signal.SIGSTOP)
        time.sleep(0.05)
        c = _arm(emu)
        time.sleep(freeze_s)
        d = _arm(emu)
        out["frozen"] = {
            "modes": d["modes"][0],
            "effective_mode": d["effective_modes"][0],
            "error_state": d["error_state"],
            "tcp_connected": d["tcp_peer"] is not None,
            "q0_moved_rad": d["positions"][0] - c["positions"][0],
        }
        t_kill = time.monotonic()
        proc.kill()
        proc.wait(5.0)

        def gone() -> dict[str, Any] | None:
            state = _arm(emu)
            return state if state["tcp_peer"] is None else None

        e = wait_until(gone, 3.0, "the daemon to see the client go")
        out["killed"] = {
            "seconds_to_notice": time.monotonic() - t_kill,
            "modes": sorted(set(e["modes"])),
            "error_state": e["error_state"],
            "endpoint": e["endpoint"],
        }
        time.sleep(0.3)
        f = _arm(emu)
        out["killed"]["q0_drift_after_rad"] = f["positions"][0] - e["positions"][0]
        log = asyncio.run(_controller_log(emu.ip))
        out["controller_log"] = log
        out["daemon_events"] = sorted({str(x.get("event")) for x in emu.lines})
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5.0)
        shutdown(emu)
    return out


async def _controller_log(ip: str) -> str:
    driver = ArmDriver(ip, timeout_s=2.0)
    try:
        await driver.connect()
        return await driver.get_log()
    finally:
        await driver.close()


# --- the emulator killed and restarted -----------------------------------------------------------


def emulator_restart(
    seconds: float = 5.0, kill_at_s: float = 1.5, down_s: float = 0.5
) -> dict[str, Any]:
    """A client holding a pose (`ResilientHold`) while its emulator is SIGKILLed and, after
    `down_s`, started again on the same address."""
    emu = launch("--plant", "double-integrator")
    hold = ResilientHold(emu.ip, give_up_s=20.0)
    events: dict[str, float] = {}
    current = [emu]

    async def scenario() -> None:
        task = asyncio.create_task(hold.run(seconds))
        t0 = time.monotonic()
        await asyncio.sleep(kill_at_s)
        events["kill_s"] = time.monotonic() - t0
        kill(emu)
        await asyncio.sleep(down_s)
        # Spawned on this thread, waited for on a worker: the daemon gets SIGTERM when the
        # thread that spawned it exits, and the workers end with `asyncio.run`.
        current[0] = await asyncio.to_thread(started, respawn(emu))
        events["restarted_s"] = time.monotonic() - t0
        await task

    try:
        asyncio.run(scenario())
    finally:
        if current[0] is not emu:
            shutdown(current[0])
    before = [t for t in hold.ticks if t.t_s < events["kill_s"]]
    ids = [t.output_id for t in before if t.output_id is not None]
    return {
        "kill_at_s": events["kill_s"],
        "restarted_at_s": events["restarted_s"],
        "ticks": len(hold.ticks),
        "ticks_before_kill": len(before),
        "expected_ticks_before_kill": events["kill_s"] * hold.rate_hz,
        "output_ids_increasing_before_kill": all(b > a for a, b in itertools.pairwise(ids)),
        "gaps": [g.as_dict() for g in hold.gaps],
        "log": hold.log,
        "ticks_after_restart_with_output": sum(
            1 for t in hold.ticks if t.t_s > events["restarted_s"] and t.output_id is not None
        ),
    }


# --- the lab's token and bind-address rules ----------------------------------------------------


def lab_rules() -> dict[str, Any]:
    """`--lab-host 0.0.0.0` without a token refuses to start (with its reason); with one, a
    request without it or with a wrong one is refused, the right one is served."""

    env = {k: v for k, v in os.environ.items() if k != "INERVE_LAB_TOKEN"}
    ip = free_loopback()
    refused = subprocess.run(
        [
            sys.executable,
            "-m",
            "emulator",
            "--arm-ip",
            ip,
            "--lab-host",
            "0.0.0.0",
            "--lab-port",
            str(free_port()),
        ],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    out: dict[str, Any] = {
        "no_token": {"exit_code": refused.returncode, "stderr": refused.stderr.strip()[-300:]}
    }
    token = "s3cret-" + os.urandom(6).hex()
    emu = launch("--plant", "double-integrator", "--lab-host", "0.0.0.0", "--lab-token", token)
    try:
        replies = {
            "missing": lab_call(emu.lab_port, "status"),
            "wrong": lab_call(emu.lab_port, "status", token="not-" + token),
            "right": lab_call(emu.lab_port, "status", token=token),
        }
        out["with_token"] = {k: (r.get("ok"), r.get("error", "")) for k, r in replies.items()}
    finally:
        shutdown(emu)
    return out


# --- the disk fills up while traces are written -------------------------------------------------


@contextlib.contextmanager
def tiny_tmpfs(size_kib: int) -> Iterator[Path]:
    """A tmpfs of `size_kib` (needs root); unmounted after."""
    where = Path(tempfile.mkdtemp(prefix="hardening-full-"))
    subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs", str(where)],
        check=True,
        capture_output=True,
    )
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False, capture_output=True)
        with contextlib.suppress(OSError):
            where.rmdir()


def can_mount() -> str | None:
    """None if a tmpfs can be mounted here, else why not."""
    if os.geteuid() != 0:
        return "mounting a tmpfs needs root"
    try:
        with tiny_tmpfs(64):
            return None
    except (OSError, subprocess.CalledProcessError) as exc:
        return f"cannot mount a tmpfs: {exc}"


async def _step_runs(emu_lab: tuple[str, int], ip: str, runs: int, sink: TraceSink) -> list[float]:
    """`runs` lockstep step responses of the lesson's gain, each handed to `sink`."""
    settles = []
    async with LabClient(*emu_lab) as lab:
        driver = ArmDriver(ip)
        await driver.connect(clear_error=True)
        try:
            for k in range(runs):
                await lab.reset()
                await driver.set_modes((Mode.EFFORT,) * 7)
                loop = HostLoop(
                    driver, JointStateFeedback(np.array([145.1, 18.5]), reference=0.05), lab=lab
                )
                trace = await loop.run(300)
                a = trace.arrays()
                settles.append(settling_time(a["t"], a["q"][:, 0] - 0.05, 0.05))
                sink.record(f"run{k}", trace)
        finally:
            await driver.close()
    return settles


def disk_full(runs: int = 6, size_kib: int = 280, close_timeout_s: float = 30.0) -> dict[str, Any]:
    """The lesson's step response `runs` times with traces saved to a disk (TMPDIR and the
    target both) that holds about three runs: does the experiment keep controlling, does it say
    so, and are the runs recorded before the disk filled complete in the target?"""
    emu = launch("--plant", "double-integrator", "--clock", "virtual")
    stderr = io.StringIO()
    out: dict[str, Any] = {"runs": runs, "tmpfs_kib": size_kib}
    saved_tmp = tempfile.tempdir
    try:
        with tiny_tmpfs(size_kib) as disk, contextlib.redirect_stderr(stderr):
            tempfile.tempdir = str(disk)
            out["disk"] = str(disk)
            target = disk / "traces"
            sink = TraceSink(Target.save(target), "hardening")
            settles = asyncio.run(_step_runs(("127.0.0.1", emu.lab_port), emu.ip, runs, sink))
            out["settle_s"] = settles
            try:
                out["close"] = f"returned {sink.close(close_timeout_s)!r}"
            except Exception as exc:
                out["close"] = f"raised {type(exc).__name__}: {str(exc)[:200]}"
            out["target_bytes"] = sum(f.stat().st_size for f in target.glob("*.rrd"))
            out["recordings_in_target"] = _recordings(target)
            out["samples_in_target"] = _samples(target) if target.exists() else {}
            out["left_on_disk"] = sorted(
                str(p.relative_to(disk)) for p in disk.rglob("*") if p.is_file()
            )
    finally:
        tempfile.tempdir = saved_tmp
        shutdown(emu)
    out["messages"] = [line for line in stderr.getvalue().splitlines() if line.strip()][-12:]
    return out


def disk_full_isolated(
    runs: int = 6, size_kib: int = 280, close_timeout_s: float = 30.0, exit_timeout_s: float = 20.0
) -> dict[str, Any]:
    """`disk_full` in a child process, and whether that process can still exit.

    A process whose disk filled must still exit (rerun's own file sink, which the client no
    longer uses, left its worker thread and rerun's exit hook blocked after ENOSPC in about one
    run in three): the child is killed after `exit_timeout_s` if not, and its tmpfs unmounted
    from here."""
    code = (
        "import json\n"
        "from soak.faults import disk_full\n"
        f"print(json.dumps(disk_full({runs}, {size_kib}, {close_timeout_s})), flush=True)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    try:
        line = _readline(proc, 180.0)
        out: dict[str, Any] = json.loads(line)
        t0 = time.monotonic()
        try:
            proc.wait(exit_timeout_s)
            out["exited"] = True
            out["exit_s"] = time.monotonic() - t0
        except subprocess.TimeoutExpired:
            out["exited"] = False
            out["exit_s"] = None
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5.0)
    for mount in Path("/proc/mounts").read_text().splitlines():
        where = mount.split()[1]
        if Path(where).name.startswith("hardening-full-") and where == out.get("disk"):
            subprocess.run(["umount", "-l", where], check=False, capture_output=True)
            with contextlib.suppress(OSError):
                Path(where).rmdir()
    return out


def _recordings(folder: Path) -> list[str] | str:
    """The recording ids rerun can read from the folder's .rrd files (or why it cannot)."""
    from rerun.chunk import RrdReader

    files = sorted(folder.glob("*.rrd"))
    if not files:
        return "no file"
    try:
        return [s.recording_id for f in files for s in RrdReader(str(f)).recordings()]
    except Exception as exc:
        return f"unreadable: {type(exc).__name__}: {exc}"


def _samples(folder: Path) -> dict[str, int]:
    """Rows of `/signals/position` per recording in the folder (a run's ticks, if complete)."""
    import warnings

    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # an index-free file is scanned, with a warning
        readers = [RrdReader(str(f)) for f in sorted(folder.glob("*.rrd"))]
        return {
            store.recording_id: sum(
                c.num_rows
                for c in reader.stream(store=store)
                .filter(content="/signals/position", is_static=False)
                .to_chunks()
            )
            for reader in readers
            for store in reader.recordings()
        }
