"""The daemon's two log formats: a readable line on a terminal, JSON lines everywhere else."""

from __future__ import annotations

import asyncio
import io
import json
import logging
import os
import re
import signal
import sys
import time

import pytest

from emulator.io.logs import JsonFormatter, TextFormatter, configure_logging, default_log_format
from emulator.lab import LabConnection
from hostio.ports import free_loopback, free_port
from protocol.compat import timeout

TEXT_LINE = re.compile(
    r"^(?P<clock>\d\d:\d\d:\d\d\.\d{3}) (?P<level>[A-Z]+) +(?P<logger>\S+)(?: (?P<arm>\S+))?  "
    r"(?P<msg>.*)$"
)


def record(msg: str = "dropped %d datagrams", *args: object, **extra: object) -> logging.LogRecord:
    rec = logging.LogRecord("emulator", logging.WARNING, __file__, 1, msg, args or (3,), None)
    rec.created = 1_700_000_000.125  # a fixed instant, so the expected clock is exact
    rec.msecs = 125.0
    rec.__dict__.update(extra)
    return rec


def test_text_line_has_local_time_level_logger_arm_and_message() -> None:
    line = TextFormatter().format(record(arm="127.0.0.2", event="udp_foreign"))
    m = TEXT_LINE.match(line)
    assert m, line
    expected_clock = time.strftime("%H:%M:%S", time.localtime(1_700_000_000.125)) + ".125"
    assert m["clock"] == expected_clock
    assert (m["level"], m["logger"], m["arm"], m["msg"]) == (
        "WARNING",
        "emulator",
        "127.0.0.2",
        "dropped 3 datagrams",
    )


def test_text_line_without_an_arm_leaves_the_column_out() -> None:
    line = TextFormatter().format(record())
    m = TEXT_LINE.match(line)
    assert m and m["arm"] is None and m["msg"] == "dropped 3 datagrams", line


def test_text_line_carries_the_traceback() -> None:
    try:
        raise RuntimeError("boom")
    except RuntimeError:
        rec = record("failed", exc_info=None)
        rec.args = ()
        rec.exc_info = sys.exc_info()
    first, *rest = TextFormatter().format(rec).splitlines()
    assert TEXT_LINE.match(first) and first.endswith("  failed"), first
    assert rest[0].startswith("Traceback") and rest[-1] == "RuntimeError: boom", rest


def test_json_line_keeps_the_epoch_time_and_extras() -> None:
    entry = json.loads(JsonFormatter().format(record(arm="127.0.0.2", event="udp_foreign")))
    assert entry == {
        "t": 1_700_000_000.125,
        "level": "warning",
        "logger": "emulator",
        "event": "udp_foreign",
        "msg": "dropped 3 datagrams",
        "arm": "127.0.0.2",
    }


def test_default_is_text_on_a_terminal_and_json_elsewhere() -> None:
    master, replica = os.openpty()
    try:
        with open(replica, "w", closefd=False) as terminal:
            assert default_log_format(terminal) == "text"
    finally:
        os.close(master)
        os.close(replica)
    assert default_log_format(io.StringIO()) == "json"
    closed = io.StringIO()
    closed.close()
    assert default_log_format(closed) == "json"


@pytest.mark.parametrize(("fmt", "formatter"), [("text", TextFormatter), ("json", JsonFormatter)])
def test_configure_logging_installs_one_handler_of_the_format(
    fmt: str, formatter: type[logging.Formatter]
) -> None:
    root = logging.getLogger()
    saved_handlers, saved_level = root.handlers[:], root.level
    try:
        configure_logging("warning", fmt)
        assert len(root.handlers) == 1
        assert type(root.handlers[0].formatter) is formatter
        assert root.level == logging.WARNING
    finally:
        root.handlers[:], root.level = saved_handlers, saved_level


def test_configure_logging_refuses_an_unknown_format() -> None:
    with pytest.raises(ValueError, match="log format 'xml'"):
        configure_logging("info", "xml")


@pytest.mark.parametrize("fmt", ["text", "json"])
async def test_daemon_logs_in_the_format_given_on_its_command_line(fmt: str) -> None:
    """`python -m emulator --log-format ...`: the start line, then a clean stop on SIGTERM."""
    lab_port = free_port()
    process = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "emulator",
        "--plant",
        "double-integrator",
        "--clock",
        "virtual",
        "--arm-ip",
        free_loopback(),
        "--lab-port",
        str(lab_port),
        "--log-format",
        fmt,
        stderr=asyncio.subprocess.PIPE,
    )
    assert process.stderr is not None
    try:
        async with timeout(30.0):
            first = (await process.stderr.readline()).decode().rstrip("\n")
            # A lab reply: the daemon's loop runs, so its signal handlers are in place.
            await asyncio.to_thread(lab_status, lab_port)
            process.send_signal(signal.SIGTERM)
            rest = (await process.stderr.read()).decode()
            assert await process.wait() == 0, rest
    finally:
        if process.returncode is None:
            process.kill()
            await process.wait()
    last = rest.splitlines()[-1]
    if fmt == "text":
        m = TEXT_LINE.match(first)
        assert m and m["level"] == "INFO" and m["msg"].startswith("serving 1 arm(s)"), first
        m = TEXT_LINE.match(last)
        assert m and m["msg"] == "stopping", last
    else:
        entry = json.loads(first)
        assert entry["event"] == "start" and entry["msg"].startswith("serving 1 arm(s)"), first
        assert json.loads(last)["event"] == "stop", last


def lab_status(port: int) -> None:
    lab = LabConnection("127.0.0.1", port, None, timeout_s=10.0)
    try:
        lab.call("status")
    finally:
        lab.close()
