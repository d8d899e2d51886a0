"""Every setting a person can type is checked, by one declaration, on the command line, in TOML
and in the lab: a bad value gives one line on stderr and exit 2 before anything starts; a good
one reaches the configuration (and, for a few examples, the running daemon's lab status).

The property tests generate command lines and TOML files from the declarations in
`emulator.settings` / `protocol.settings`: valid values, and invalid ones (NaN, ±inf, below
and above the range, zero, wrong types, unknown keys and flags). `make test` runs a bounded
number of examples; for a longer run set `INERVE_SETTINGS_EXAMPLES` (examples per property,
default 60) and `INERVE_SETTINGS_DAEMONS` (daemons started, default 3), e.g.

    INERVE_SETTINGS_EXAMPLES=2000 INERVE_SETTINGS_DAEMONS=20 \\
        .venv/bin/python -m pytest tests/emulator/test_settings.py -q
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import math
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from unittest import mock

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import emulator.__main__ as emulator_main
import emulator.lab as lab_cli
from client.lab import LabClient
from emulator.config import DaemonConfig, load
from emulator.settings import (
    ARM,
    CLOCK,
    DAEMON,
    LAB_ENABLED,
    LAB_HOST,
    LAB_TOKEN,
    RATE_HZ,
    REPLY_DELAY_US,
    TomlFile,
)
from harness.inprocess import address, daemon
from protocol.lab import LabError, parse_request
from protocol.settings import (
    IMPAIRMENT,
    LATENCY_MS,
    PAYLOAD_KG,
    WATCHDOG_ACTIONS,
    WATCHDOG_MS,
    ConfigError,
    Setting,
)

EXAMPLES = int(os.environ.get("INERVE_SETTINGS_EXAMPLES", "60"))
DAEMONS = int(os.environ.get("INERVE_SETTINGS_DAEMONS", "3"))
ROOT = Path(__file__).resolve().parents[2]


# --- running the programs ----------------------------------------------------------------------


@dataclass
class Outcome:
    status: int
    stderr: str
    config: DaemonConfig | None  # what `serve` would have been given (valid settings only)

    @property
    def lines(self) -> list[str]:
        return self.stderr.splitlines()


def run_emulator(argv: list[str]) -> Outcome:
    """`emulator.__main__.main(argv)` in-process; `serve` is replaced, so a valid configuration
    is recorded instead of served (nothing binds, nothing blocks)."""
    served: list[DaemonConfig] = []

    async def serve(config: DaemonConfig) -> None:
        served.append(config)

    err = io.StringIO()
    with (
        mock.patch.object(emulator_main, "serve", serve),
        mock.patch.object(emulator_main, "configure_logging"),
        mock.patch.object(emulator_main.signal, "signal"),  # main ignores SIGINT once done
        contextlib.redirect_stderr(err),
    ):
        status = emulator_main.main(argv)
    return Outcome(status, err.getvalue(), served[0] if served else None)


def refused(outcome: Outcome) -> str:
    """The one line of a refusal (exit 2, nothing served, no traceback)."""
    assert outcome.status == 2, outcome
    assert outcome.config is None
    assert len(outcome.lines) == 1, outcome.stderr
    assert "Traceback" not in outcome.stderr
    return outcome.lines[0]


# --- the issue's table -------------------------------------------------------------------------

ISSUE_ROWS = [
    (["--rate-hz", "0"], "--rate-hz"),
    (["--rate-hz", "nan"], "--rate-hz"),
    (["--rate-hz", "-1"], "--rate-hz"),
    (["--rate-hz", "1e9"], "--rate-hz"),
    (["--payload-kg", "-1"], "--payload-kg"),
    (["--payload-kg", "nan"], "--payload-kg"),
]


@pytest.mark.parametrize(("argv", "flag"), ISSUE_ROWS, ids=lambda x: " ".join(x))
def test_each_row_of_the_issue_gives_one_line_and_exit_2(argv: list[str], flag: str) -> None:
    line = refused(run_emulator(argv))
    assert flag in line and repr(argv[1]) in line, line
    assert "[1, 5000] Hz" in line or "[0, 1.5] kg" in line, line


@pytest.mark.parametrize(
    "argv",
    [
        ["--rate-hz", "0"],
        ["--rate-hz", "nan"],
        ["--payload-kg", "-1"],
        ["--seed", "x"],
        ["--config", "/nonexistent/arms.toml"],
        ["--no-such-flag"],
    ],
    ids=" ".join,
)
def test_the_real_program_exits_2_with_one_line(argv: list[str]) -> None:
    """As a person runs it: a separate process, its real exit status and stderr."""
    done = subprocess.run(
        [sys.executable, "-m", "emulator", *argv],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert done.returncode == 2, done
    assert len(done.stderr.splitlines()) == 1 and "Traceback" not in done.stderr, done.stderr
    assert done.stderr.startswith("inerve-emulator: error: "), done.stderr
    assert done.stdout == ""


def test_an_address_this_host_lacks_is_named_in_one_line() -> None:
    """Binding is local: 198.51.100.7 (a documentation address) is on no interface here, so the
    bind fails before any datagram could leave."""
    done = subprocess.run(
        [sys.executable, "-m", "emulator", "--arm-ip", "198.51.100.7", "--log-format", "text"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert done.returncode == 2, done
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert "198.51.100.7 UDP 50000" in lines[0] and "not an address of this host" in lines[0]


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--lab-port", "70000"], ["--lab-port", "'70000'", "[0, 65535]"]),
        (["--seed", "-1"], ["--seed", "integer"]),
        (["--seed", "1.5"], ["--seed", "integer"]),
        (["--watchdog-ms", "0"], ["--watchdog-ms", "[1, 3600000] ms"]),
        (["--watchdog-ms", "inf"], ["--watchdog-ms"]),
        (["--latency-ms", "10001"], ["--latency-ms", "[0, 10000] ms"]),
        (["--delay-ms", "-inf"], ["--delay-ms", "'-inf'"]),
        (["--uplink-jitter-ms", "nan"], ["--uplink-jitter-ms"]),
        (["--downlink-loss-pct", "101"], ["--downlink-loss-pct", "[0, 100] %"]),
        (["--loss-gemodel", "1", "nan"], ["--loss-gemodel"]),
        (["--loss-gemodel", "1", "2", "3", "4", "5"], ["--loss-gemodel", "5 values"]),
        (["--loss-pct", "1", "--loss-gemodel", "1"], ["choose one loss model"]),
        (["--arm-ip", "localhost"], ["--arm-ip", "IPv4"]),
        (["--arm-ip", "127.0.0.2", "--arm-ip", "127.0.0.2"], ["its own address"]),
        (["--firmware-version", "1.12"], ["--firmware-version", "1.9, 1.10 or 1.11"]),
        (["--end-effector", "hook"], ["--end-effector", "hook"]),
        (["--lab-host", "0.0.0.0"], ["needs --lab-token"]),
        (
            ["--lab-host", "127.0.0.300"],
            ["--lab-host", "'127.0.0.300'", "expected an IPv4 address"],
        ),
        (["--rate-hz"], ["--rate-hz", "expected one argument"]),
    ],
    ids=lambda x: " ".join(x),
)
def test_other_refusals_name_the_flag_the_value_and_what_is_allowed(
    argv: list[str], words: list[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("INERVE_LAB_TOKEN", raising=False)
    line = refused(run_emulator(argv))
    for word in words:
        assert word in line, line


def test_latency_ms_is_the_name_and_delay_ms_still_works(tmp_path: Path) -> None:
    assert load(["--latency-ms", "40"]).arms[0].uplink.delay_ms == 40.0
    assert load(["--delay-ms", "40"]).arms[0].downlink.delay_ms == 40.0
    for key in ("latency_ms", "delay_ms"):
        path = tmp_path / f"{key}.toml"
        path.write_text(f"[impairment.uplink]\n{key} = 7\n")
        assert load(["--config", str(path)]).arms[0].uplink.delay_ms == 7.0
        request = parse_request({"op": "set_impairment", "impairment": {key: 7}})
        assert request.spec.delay_ms == 7.0  # type: ignore[union-attr]
    both = tmp_path / "both.toml"
    both.write_text("[impairment.uplink]\nlatency_ms = 7\ndelay_ms = 8\n")
    with pytest.raises(ConfigError, match=r"both.toml:3: impairment\.uplink\.delay_ms"):
        load(["--config", str(both)])
    with pytest.raises(LabError, match="give it once"):
        parse_request({"op": "set_impairment", "impairment": {"latency_ms": 7, "delay_ms": 8}})


# --- TOML: file, line and key ------------------------------------------------------------------

ARMS_TOML = """\
# two arms
clock = "virtual"
"seed" = 7
lab_token = '''
a = 1
'''
[impairment.uplink]
latency_ms = 40   # ms
[[arm]]
ip = "127.0.0.2"
[[arm]]
ip = "127.0.0.3"
payload_kg = 2.0
[arm.impairment.downlink]
loss_pct = nan
"""


def test_toml_lines_are_found_for_nested_tables_and_arrays(tmp_path: Path) -> None:
    path = tmp_path / "arms.toml"
    path.write_text(ARMS_TOML)
    lines = TomlFile._index(ARMS_TOML)
    assert lines[("clock",)] == 2 and lines[("seed",)] == 3
    assert ("a",) not in lines  # inside a multi-line string, not a key
    assert lines[("impairment", "uplink", "latency_ms")] == 8
    assert lines[("arm", 0, "ip")] == 10 and lines[("arm", 1, "ip")] == 12
    assert lines[("arm", 1, "payload_kg")] == 13
    assert lines[("arm", 1, "impairment", "downlink", "loss_pct")] == 15
    with pytest.raises(ConfigError) as caught:
        load(["--config", str(path)])
    assert str(caught.value) == (
        f"{path}:13: arm[1].payload_kg: 2.0; expected a finite number within [0, 1.5] kg"
    )
    path.write_text(ARMS_TOML.replace("payload_kg = 2.0", "payload_kg = 1.0"))
    with pytest.raises(
        ConfigError, match=r"arms.toml:15: arm\[1\]\.impairment\.downlink\.loss_pct: nan"
    ):
        load(["--config", str(path)])


def test_a_toml_arm_replaced_by_flags_is_still_checked(tmp_path: Path) -> None:
    path = tmp_path / "arm.toml"
    path.write_text('[[arm]]\nip = "127.0.0.2"\nplant = "wxai"\npayload_kg = -0.5\n')
    with pytest.raises(ConfigError, match=r"arm.toml:4: arm\[0\]\.payload_kg: -0.5"):
        load(["--config", str(path), "--arm-ip", "127.0.0.9"])
    path.write_text('arm_ip = ["127.0.0.2", "127.0.0.3"]\n')
    assert [a.ip for a in load(["--config", str(path)]).arms] == ["127.0.0.2", "127.0.0.3"]
    path.write_text('arm_ip = ["127.0.0.2", "::1"]\n')
    with pytest.raises(ConfigError, match=r"arm.toml:1: arm_ip: '::1'; expected an IPv4"):
        load(["--config", str(path)])


# --- the lab checks what the command line checks -----------------------------------------------

LAB_SHARED: list[tuple[Setting, Any]] = [
    *(
        (s, lambda v, f=f: {"op": "set_impairment", "impairment": {f: v}})
        for f, s in IMPAIRMENT.items()
        if s.kind is float
    ),
    (PAYLOAD_KG, lambda v: {"op": "payload", "kg": v}),
    (WATCHDOG_MS, lambda v: {"op": "watchdog", "action": "idle", "timeout_ms": v}),
]


def numbers(s: Setting) -> st.SearchStrategy[float]:
    """Numbers in, at and beyond the setting's range, and the non-finite ones."""
    assert s.lo is not None and s.hi is not None
    return st.one_of(
        st.floats(s.lo, s.hi),
        st.sampled_from(
            [s.lo, s.hi, 0.0, -0.0, -1.0, s.hi * 10, 1e300, math.nan, math.inf, -math.inf]
        ),
        st.floats(allow_nan=True, allow_infinity=True),
    )


@settings(max_examples=EXAMPLES)
@given(st.sampled_from(LAB_SHARED).flatmap(lambda sr: st.tuples(st.just(sr), numbers(sr[0]))))
def test_the_lab_accepts_exactly_what_the_command_line_accepts(case: Any) -> None:
    (setting, request), value = case
    try:
        setting.parse(repr(value))
        cli_ok = True
    except ConfigError:
        cli_ok = False
    try:
        parse_request(request(value))
        lab_ok = True
    except LabError:
        lab_ok = False
    assert cli_ok == lab_ok == (math.isfinite(value) and setting.lo <= value <= setting.hi)


# --- generated command lines -------------------------------------------------------------------


@dataclass(frozen=True)
class Given:
    """One setting given on the command line or in TOML, and whether it is valid."""

    setting: Setting
    value: Any
    valid: bool
    where: str = ""  # "", "uplink", "downlink" for impairment settings; "arm" for arm tables
    name: str = ""  # the name used (an alias, for latency_ms/delay_ms)


def bad_values(s: Setting) -> st.SearchStrategy[Any]:
    """Values of the wrong type or outside the range (as typed values; text is derived)."""
    if s.choices:
        return st.sampled_from(["bogus", "", s.choices[0].upper(), 1, True])
    if s.kind is bool:
        return st.sampled_from(["yes", 1, 0.0])
    if s.kind is str:
        return st.sampled_from([1, 2.5, True, ["a"]])
    assert s.lo is not None and s.hi is not None
    outside = [math.nan, math.inf, -math.inf, s.hi * 2 + 1, 1e300, "ten", True, [1]]
    outside += [s.lo - 1] if not s.lo_open else [s.lo]
    if s.kind is int:
        outside += [1.5, float(s.lo), int(s.hi) + 1]
    return st.sampled_from(outside)


def good_values(s: Setting) -> st.SearchStrategy[Any]:
    if s.choices:
        return st.sampled_from(s.choices)
    if s.kind is bool:
        return st.booleans()
    if s.kind is str:
        return st.text("abcdefghij0123456789_", min_size=1, max_size=12)  # no leading "-"
    assert s.lo is not None and s.hi is not None
    if s.kind is int:
        return st.integers(int(s.lo), int(s.hi))
    return st.floats(s.lo, s.hi, exclude_min=s.lo_open)


CLI_DAEMON = [s for s in DAEMON.values() if s not in (LAB_HOST, LAB_ENABLED)]
"""Flags with a value (`--no-lab` takes none; a lab host off loopback needs a token)."""
CLI_ARM = list(ARM.values())
CLI_IMPAIRMENT = [
    IMPAIRMENT[f] for f in ("delay_ms", "jitter_ms", "correlation_pct", "loss_pct", "duplicate_pct")
]
"""The impairment flags with one value (Gilbert-Elliott's take up to four: `--loss-gemodel`)."""
TOML_IMPAIRMENT = [s for s in IMPAIRMENT.values() if s not in CLI_IMPAIRMENT]


@st.composite
def given_setting(draw: st.DrawFn, valid: bool, toml: bool = False) -> Given:
    pool = [*CLI_DAEMON, *CLI_ARM, *CLI_IMPAIRMENT, IMPAIRMENT["distribution"]]
    if toml:
        pool += [*TOML_IMPAIRMENT, LAB_ENABLED]
    elif not valid:  # on a command line every word is text: free text cannot be mistyped
        pool = [s for s in pool if s.kind is not str or s.choices]
    s = draw(st.sampled_from(pool))
    value = draw(good_values(s) if valid else bad_values(s))
    where = ""
    if s in IMPAIRMENT.values():
        where = draw(st.sampled_from(["", "uplink", "downlink"]))
    elif s in CLI_ARM and toml:
        where = draw(st.sampled_from(["", "arm"]))
    return Given(s, value, valid, where, draw(st.sampled_from(s.names)))


def as_text(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)  # exact: parses back to the same float
    if isinstance(value, bool):
        return str(value).lower()
    return str(value)


def flag_of(g: Given) -> str:
    prefix = f"{g.where}-" if g.where else ""
    name = "jitter_distribution" if g.name == "distribution" else g.name
    return f"--{prefix}{name.replace('_', '-')}"


def configured(cfg: DaemonConfig, g: Given) -> list[Any]:
    """Where `g` lands in the configuration (every place it applies to)."""
    if g.setting.name in DAEMON:
        return [getattr(cfg, g.setting.name)]
    if g.setting in ARM.values():
        return [getattr(a, g.setting.name) for a in cfg.arms]
    field = next(f for f, s in IMPAIRMENT.items() if s is g.setting)
    links = {"": ("uplink", "downlink"), "uplink": ("uplink",), "downlink": ("downlink",)}
    return [getattr(getattr(a, link), field) for a in cfg.arms for link in links[g.where]]


def distinct(items: list[Given]) -> list[Given]:
    """One entry per setting (given twice, or for both directions and one, the later or the
    narrower wins: right, but not what this check is about)."""
    seen: dict[str, Given] = {}
    for g in items:
        seen.setdefault(g.setting.name, g)
    return list(seen.values())


command_lines = st.tuples(
    st.lists(given_setting(valid=True), max_size=5).map(distinct),
    st.one_of(st.none(), given_setting(valid=False), st.just("--no-such-flag")),
)


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(command_lines)
def test_generated_command_lines(case: tuple[list[Given], Given | str | None]) -> None:
    good, bad = case
    argv: list[str] = []
    for g in good:
        argv += [flag_of(g), as_text(g.value)]
    if isinstance(bad, Given):
        argv += [flag_of(bad), as_text(bad.value)]
    elif bad is not None:
        argv.append(bad)
    outcome = run_emulator(argv)
    if bad is None:
        assert outcome.status == 0 and outcome.stderr == "", outcome
        assert outcome.config is not None
        for g in good:
            assert all(v == g.value for v in configured(outcome.config, g)), (g, outcome.config)
    else:
        line = refused(outcome)
        named = flag_of(bad) if isinstance(bad, Given) else bad
        assert named in line, line


# --- generated TOML files ----------------------------------------------------------------------


def toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return (
            "nan"
            if math.isnan(value)
            else ("inf" if value > 0 else "-inf")
            if math.isinf(value)
            else repr(value)
        )
    if isinstance(value, str):
        return '"' + value + '"'
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return str(value)


def render(good: list[Given], bad: Given | str | None) -> tuple[str, int, str]:
    """TOML text with every given setting; (text, line of the bad key, its dotted key)."""
    top: list[str] = []
    tables: dict[str, list[str]] = {
        "impairment.both": [],
        "impairment.uplink": [],
        "impairment.downlink": [],
        "arm": [],
    }
    entries = [*((g, False) for g in good)]
    if bad is not None:
        entries.append((bad, True))  # type: ignore[arg-type]
    marker = "# the bad one"
    for g, is_bad in entries:
        if isinstance(g, str):  # an unknown key
            top.append(f"{g} = 1 {marker}")
            continue
        line = f"{g.name} = {toml_value(g.value)}" + (f" {marker}" if is_bad else "")
        if g.setting in IMPAIRMENT.values():
            tables[f"impairment.{g.where or 'both'}"].append(line)
        elif g.where == "arm":
            tables["arm"].append(line)
        else:
            top.append(line)
    text = [*top]
    for name, lines in tables.items():
        if name == "arm":
            text += ["[[arm]]", 'ip = "127.0.0.2"', *lines]
        elif lines:
            text += [f"[{name}]", *lines]
    number = next((n for n, line in enumerate(text, 1) if marker in line), 0)
    key = ""
    if isinstance(bad, Given):
        section = (
            f"impairment.{bad.where or 'both'}."
            if bad.setting in IMPAIRMENT.values()
            else ("arm[0]." if bad.where == "arm" else "")
        )
        key = section + bad.name
    elif bad is not None:
        key = bad
    return "\n".join(text) + "\n", number, key


toml_files = st.tuples(
    st.lists(given_setting(valid=True, toml=True), max_size=6).map(distinct),
    st.one_of(
        st.none(),
        given_setting(valid=False, toml=True),
        st.sampled_from(["colour", "rate", "delay_ms"]),  # unknown at the top level
    ),
)


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(toml_files)
def test_generated_toml_files(tmp_path_factory: pytest.TempPathFactory, case: Any) -> None:
    good, bad = case
    if isinstance(bad, Given):  # a key given twice is a TOML syntax error, not this check
        good = [g for g in good if g.setting is not bad.setting]
    text, line, key = render(good, bad)
    path = tmp_path_factory.mktemp("toml") / "generated.toml"
    path.write_text(text)
    outcome = run_emulator(["--config", str(path)])
    if bad is None:
        assert outcome.status == 0 and outcome.stderr == "", (outcome, text)
        assert outcome.config is not None
        for g in good:
            assert all(v == g.value for v in configured(outcome.config, g)), (g, text)
    else:
        message = refused(outcome)
        assert message.startswith(f"inerve-emulator: error: {path}:{line}: {key}:"), (message, text)


# --- the running daemon reports what it was given -----------------------------------------------

daemon_settings = st.fixed_dictionaries(
    {
        "rate_hz": good_values(RATE_HZ),
        "clock": good_values(CLOCK),
        "firmware_version": st.sampled_from(["1.9", "1.10", "1.11", "1.11.1", "1.10.0"]),
        "watchdog": st.sampled_from(WATCHDOG_ACTIONS),
        "watchdog_ms": good_values(WATCHDOG_MS),
        "latency_ms": good_values(LATENCY_MS),
        "uplink_loss_pct": good_values(IMPAIRMENT["loss_pct"]),
        "downlink_jitter_ms": good_values(IMPAIRMENT["jitter_ms"]),
        "payload_kg": good_values(PAYLOAD_KG),
        "reply_delay_us": good_values(REPLY_DELAY_US),
    }
)


@settings(max_examples=DAEMONS, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(daemon_settings)
def test_a_started_daemon_reports_its_settings_through_the_lab(values: dict[str, Any]) -> None:
    argv: list[str] = []
    for key, value in values.items():
        argv += [f"--{key.replace('_', '-')}", as_text(value)]

    async def check() -> None:
        async with daemon(*argv) as d, LabClient(*address(d)) as lab:
            status = await lab.status()
            assert status["rate_hz"] == values["rate_hz"]
            assert status["clock"] == values["clock"]
            realtime = values["clock"] == "realtime"
            assert status["reply_delay_us"] == (values["reply_delay_us"] if realtime else 0.0)
            assert status["firmware"].startswith(values["firmware_version"])
            (arm,) = status["arms"]
            assert arm["watchdog"]["action"] == values["watchdog"]
            assert arm["watchdog"]["timeout_ms"] == pytest.approx(values["watchdog_ms"], rel=1e-12)
            up, down = arm["uplink"]["impairment"], arm["downlink"]["impairment"]
            assert up["delay_ms"] == down["delay_ms"] == values["latency_ms"]
            assert up["loss_pct"] == values["uplink_loss_pct"] and down["loss_pct"] == 0.0
            assert down["jitter_ms"] == values["downlink_jitter_ms"] and up["jitter_ms"] == 0.0
            # Not in the lab's status: the payload, read from the daemon's own configuration.
            assert d.config.arms[0].payload_kg == values["payload_kg"]

    asyncio.run(check())


# --- the lab's command line ---------------------------------------------------------------------


def run_lab_cli(argv: list[str]) -> Outcome:
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        status = lab_cli.main(["--lab-port", "1", *argv])  # nothing listens: a refusal is first
    return Outcome(status, err.getvalue(), None)


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["payload", "nan"], "kg"),
        (["payload", "2"], "kg"),
        (["watchdog", "idle", "--timeout-ms", "0"], "--timeout-ms"),
        (["advance", "inf"], "DT"),
        (["subscribe", "--rate-hz", "0"], "--rate-hz"),
        (["set-impairment", "--latency-ms", "nan"], "--latency-ms"),
        (["set-impairment", "--loss-pct", "1", "--loss-gemodel", "1"], "--loss-pct"),
        (["fault", "inject", "stuck", "--joint", "7"], "--joint"),
        (["--timeout", "0", "status"], "--timeout"),
    ],
    ids=lambda x: " ".join(x),
)
def test_the_lab_cli_refuses_before_connecting(argv: list[str], flag: str) -> None:
    line = refused(run_lab_cli(argv))  # exit 3 (no lab) would mean it had tried to connect
    assert flag in line and line.startswith("python -m emulator.lab: error: "), line


def test_the_lab_cli_still_reports_no_lab_for_good_values() -> None:
    outcome = run_lab_cli(["payload", "1.5"])
    assert outcome.status == 3 and "no lab" in outcome.stderr


def test_declarations_are_complete() -> None:
    """Every declared number has a finite range, every choice a default among its choices."""
    for s in [*DAEMON.values(), *ARM.values(), *IMPAIRMENT.values(), LAB_TOKEN]:
        if s.kind in (int, float):
            assert s.lo is not None and s.hi is not None and math.isfinite(s.hi), s
            assert s.in_range(s.default), s
        if s.choices:
            assert s.default in s.choices, s
