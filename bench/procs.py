"""What several benchmarks share: daemons and other servers as child processes, free loopback
addresses, a process's CPU time and resident set, and distribution summaries.

Every child is ours, started here and stopped by its pid (SIGCONT, then SIGINT, then SIGKILL
after a timeout); every stderr is read for the child's whole life, since a full pipe would
stall its loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import json
import os
import signal
import sys
from collections import deque
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hostio.ports import free_port

START_TIMEOUT_S = 60.0
CONNECT_TIMEOUT_S = 10.0
"""A driver's patience with a daemon that is slow to answer (an overloaded host)."""
STOP_TIMEOUT_S = 10.0
CLK_TCK = os.sysconf("SC_CLK_TCK")


# --- addresses ------------------------------------------------------------------------------


# --- a process's resources ------------------------------------------------------------------


def cpu_seconds(pid: int) -> float:
    """utime + stime of `pid` (all its threads), from /proc/<pid>/stat."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def memory_kb(pid: int) -> dict[str, int]:
    """VmRSS, VmHWM (peak resident) and the resident set's parts, in kB."""
    out: dict[str, int] = {}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM", "RssAnon", "RssFile", "RssShmem"):
                out[key] = int(value.split()[0])
    return out


def host_cpus() -> list[int]:
    return sorted(os.sched_getaffinity(0))


# --- child processes ------------------------------------------------------------------------


@dataclass
class Child:
    """A child process whose stderr (and optionally stdout) lines are kept in a tail."""

    name: str
    proc: asyncio.subprocess.Process
    tail: deque[str] = field(default_factory=lambda: deque(maxlen=40))
    readers: list[asyncio.Task[None]] = field(default_factory=list)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def pause(self) -> None:
        """SIGSTOP: the child takes no CPU (nor timer wake-ups) until `resume`."""
        if self.proc.returncode is None:
            os.kill(self.pid, signal.SIGSTOP)

    def resume(self) -> None:
        if self.proc.returncode is None:
            os.kill(self.pid, signal.SIGCONT)

    def describe(self) -> str:
        return f"{self.name} (pid {self.pid}):\n" + "\n".join(self.tail)


@contextlib.asynccontextmanager
async def child(
    name: str,
    argv: Sequence[str],
    ready: Callable[[str], bool],
    cpus: set[int] | None = None,
    env: dict[str, str] | None = None,
    stop_timeout_s: float = STOP_TIMEOUT_S,
) -> AsyncIterator[Child]:
    """Start `argv`, wait until a line of its stderr or stdout satisfies `ready`, yield it;
    on exit stop it by its pid (SIGCONT in case it was paused, SIGINT, SIGKILL after
    `stop_timeout_s`). It is killed too if this process dies first (PR_SET_PDEATHSIG)."""
    proc = await asyncio.create_subprocess_exec(
        *argv,
        stdin=asyncio.subprocess.DEVNULL,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
        env=env,
        preexec_fn=die_with_parent,
    )
    if cpus is not None:
        os.sched_setaffinity(proc.pid, cpus)  # before it has imported anything, or started threads
    c = Child(name, proc)
    started = asyncio.get_running_loop().create_future()

    async def read(stream: asyncio.StreamReader | None) -> None:
        assert stream is not None
        async for raw in stream:
            line = raw.decode(errors="replace").rstrip()
            c.tail.append(line)
            if not started.done() and ready(line):
                started.set_result(None)
        if not started.done():
            started.set_exception(RuntimeError(f"{name} exited before it was ready"))

    c.readers = [asyncio.create_task(read(proc.stderr)), asyncio.create_task(read(proc.stdout))]
    try:
        try:
            await asyncio.wait_for(started, START_TIMEOUT_S)
        except (asyncio.TimeoutError, RuntimeError) as exc:
            raise RuntimeError(f"{exc or 'timed out'}: {c.describe()}") from None
        yield c
    finally:
        if proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGCONT)
                proc.send_signal(signal.SIGINT)
            try:
                await asyncio.wait_for(proc.wait(), stop_timeout_s)
            except asyncio.TimeoutError:
                proc.kill()  # our own child, by its pid
                await proc.wait()
        for task in c.readers:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(task, 2.0)


PR_SET_PDEATHSIG = 1
_libc = ctypes.CDLL(None, use_errno=True)


def die_with_parent() -> None:
    """In the child before exec: SIGKILL when the benchmark dies (no orphaned daemons)."""
    _libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)


def _daemon_started(line: str) -> bool:
    with contextlib.suppress(ValueError, AttributeError):
        return bool(json.loads(line).get("event") == "start")
    return False


@dataclass
class Daemon:
    child: Child
    lab_port: int
    ips: list[str]

    @property
    def pid(self) -> int:
        return self.child.pid


@contextlib.asynccontextmanager
async def daemon(
    ips: Sequence[str],
    plant: str = "wxai",
    extra: Sequence[str] = (),
    cpus: set[int] | None = None,
    stop_timeout_s: float = STOP_TIMEOUT_S,
) -> AsyncIterator[Daemon]:
    """`python -m emulator` serving one arm per address (payload 0 kg), its lab on a free port,
    under the normal scheduler unless `extra` asks otherwise: the baselines it is compared with
    (the bare timerfd loop, the echo server) run under it too."""
    port = free_port()
    argv = [sys.executable, "-m", "emulator", "--lab-port", str(port), "--plant", plant]
    argv += ["--payload-kg", "0", "--rt-priority", "0", *extra]
    for ip in ips:
        argv += ["--arm-ip", ip]
    async with child("emulator", argv, _daemon_started, cpus, stop_timeout_s=stop_timeout_s) as c:
        yield Daemon(c, port, list(ips))


# --- distributions --------------------------------------------------------------------------


def dist(values: Sequence[float] | np.ndarray, prefix: str = "") -> dict[str, float | int]:
    """n, mean, std, p50, p99, max (and p1 and min) of `values`, keys prefixed."""
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {f"{prefix}n": 0}
    return {
        f"{prefix}n": int(a.size),
        f"{prefix}mean": float(a.mean()),
        f"{prefix}std": float(a.std()),
        f"{prefix}min": float(a.min()),
        f"{prefix}p1": float(np.percentile(a, 1)),
        f"{prefix}p50": float(np.percentile(a, 50)),
        f"{prefix}p99": float(np.percentile(a, 99)),
        f"{prefix}max": float(a.max()),
    }


def ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b else None


def fmt(x: float | None, spec: str = "8.3f", width: int = 8) -> str:
    return format(x, spec) if x is not None else "-".rjust(width)


# --- a client holding an arm where it is ------------------------------------------------------


async def connect_holding(ip: str) -> tuple[Any, Any]:
    """An `ArmDriver` connected to `ip`, every joint in position mode, and the command that
    holds the arm at its first reported pose: (driver, robot_input)."""
    from client.driver import ArmDriver, ConnectionLost
    from protocol.wire import JointInput, Mode, RobotInput

    driver = ArmDriver(ip, timeout_s=CONNECT_TIMEOUT_S)
    await driver.connect()
    try:
        await driver.set_modes((Mode.POSITION,) * 7)
        for attempt in range(5):  # an overloaded daemon may take a while to answer
            driver.poll()
            try:
                first = await driver.wait_output(CONNECT_TIMEOUT_S / 5)
                break
            except ConnectionLost:
                if attempt == 4:
                    raise
    except BaseException:
        await driver.close()
        raise
    hold = RobotInput(tuple(JointInput.position_command(j.position) for j in first.output.joints))
    driver.drain()
    return driver, hold


class Hold:
    """A `HostLoop` controller: position mode, commanding the first position seen."""

    def __init__(self) -> None:
        self.q: np.ndarray | None = None

    def reset(self) -> None:
        self.q = None

    def __call__(self, obs: Any) -> Any:
        from protocol.wire import JointInput, RobotInput

        if self.q is None:
            self.q = obs.q.copy()
        return RobotInput(tuple(JointInput.position_command(float(x)) for x in self.q))
