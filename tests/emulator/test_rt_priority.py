"""--rt-priority: the firmware's loop under SCHED_FIFO, as the process's own scheduler shows.

In a separate process: the scheduler is per thread, and a test must not leave its own
pytest process real-time. By default (`--rt-priority -1`) the daemon takes SCHED_FIFO 20 where
it may, and where the kernel refuses (no root, no CAP_SYS_NICE, no RLIMIT_RTPRIO) it must say
so once and serve anyway, reporting 0; `--rt-priority 0` keeps the normal scheduler unasked.
"""

from __future__ import annotations

import os

import pytest

from harness.inprocess import daemon
from harness.process import launch, shutdown, status


def _may_raise_priority() -> bool:
    """Whether this process may use SCHED_FIFO (tried on this thread, which is left as it was)."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except PermissionError:
        return False
    os.sched_setscheduler(0, policy, param)
    return True


def test_the_loop_runs_at_the_priority_asked_for_or_says_why_not() -> None:
    emu = launch("--plant", "double-integrator", "--rt-priority", "20")
    try:
        got = status(emu)["rt_priority"]
        policy = os.sched_getscheduler(emu.process.pid)
        if _may_raise_priority():
            assert got == 20
            assert policy == os.SCHED_FIFO
            assert os.sched_getparam(emu.process.pid).sched_priority == 20
            assert "(SCHED_FIFO 20)" in emu.events("start")[0]["msg"]
        else:
            assert got == 0 and policy == os.SCHED_OTHER
            assert len(emu.events("rt_priority")) == 1
    finally:
        shutdown(emu)


@pytest.mark.parametrize("args", [(), ("--rt-priority", "-1")], ids=["default", "-1"])
def test_minus_one_takes_priority_20_where_it_may_and_says_so_where_not(
    args: tuple[str, ...],
) -> None:
    emu = launch("--plant", "double-integrator", *args)
    try:
        got = status(emu)["rt_priority"]
        if _may_raise_priority():
            assert got == 20
            assert os.sched_getscheduler(emu.process.pid) == os.SCHED_FIFO
            assert not emu.events("rt_priority")
        else:
            assert got == 0 and os.sched_getscheduler(emu.process.pid) == os.SCHED_OTHER
            (said,) = emu.events("rt_priority")
            assert said["level"] == "info" and "SCHED_FIFO 20 refused" in said["msg"], said
    finally:
        shutdown(emu)


def test_0_keeps_the_normal_scheduler_without_asking() -> None:
    emu = launch("--plant", "double-integrator", "--rt-priority", "0")
    try:
        assert status(emu)["rt_priority"] == 0
        assert os.sched_getscheduler(emu.process.pid) == os.SCHED_OTHER
        assert not emu.events("rt_priority")
    finally:
        shutdown(emu)


async def test_an_in_process_daemon_keeps_the_normal_scheduler_unless_asked() -> None:
    """The harness's in-process daemon runs in the test's thread: not real-time by default."""
    async with daemon("--plant", "double-integrator") as d:
        running = d.rt_priority, os.sched_getscheduler(0)
    assert running == (0, os.SCHED_OTHER)


async def test_an_in_process_daemon_gives_its_thread_back_as_it_found_it() -> None:
    """Scripts and tests run the daemon in their own thread: stopping it restores the thread's
    scheduler, so the rest of the process does not stay real-time."""
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    allowed = _may_raise_priority()
    async with daemon("--plant", "double-integrator", "--rt-priority", "5") as d:
        running = d.rt_priority, os.sched_getscheduler(0)
    assert running == ((5, os.SCHED_FIFO) if allowed else (0, before[0]))
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
