"""Every experiment flag is checked by its declaration (client/settings.py) while the command
line is parsed: a bad value gives one line and exit 2 before any connection is made.

The property test generates command lines for each experiment from the declarations, valid
and invalid; `INERVE_SETTINGS_EXAMPLES` raises its number of examples (default 60), as in
tests/emulator/test_settings.py.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any
from unittest import mock

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import client.__main__ as client_main
from client.settings import COMMON, EXPERIMENTS
from protocol.settings import Setting

EXAMPLES = int(os.environ.get("INERVE_SETTINGS_EXAMPLES", "60"))
ROOT = Path(__file__).resolve().parents[2]


def run_client(argv: list[str]) -> tuple[int, str]:
    """`python -m client argv` in-process, with every way of reaching a controller cut."""
    err = io.StringIO()
    connect = mock.AsyncMock(side_effect=AssertionError("a connection was attempted"))
    with (
        mock.patch.object(client_main.Session, "open", connect),  # every experiment's way in
        contextlib.redirect_stderr(err),
        contextlib.redirect_stdout(io.StringIO()),
    ):
        status = client_main.main(argv)
    assert not connect.called
    return status, err.getvalue()


def refused(status: int, stderr: str) -> str:
    assert status == 2, stderr
    assert len(stderr.splitlines()) == 1 and "Traceback" not in stderr, stderr
    assert stderr.startswith("python -m client: error: "), stderr
    return stderr


ISSUE_ROWS = [
    ["sweep", "--rate-hz", "0"],
    ["sweep", "--R", "-1"],
    ["sweep", "--q-tol", "0"],
    ["sweep", "--step", "nan"],
    ["augmented", "--delay-ms", "nan"],
]


@pytest.mark.parametrize("argv", ISSUE_ROWS, ids=" ".join)
def test_each_row_of_the_issue_gives_one_line_and_exit_2(argv: list[str]) -> None:
    line = refused(*run_client(argv))
    assert argv[1] in line and repr(argv[2]) in line and "expected" in line, line


@pytest.mark.parametrize(
    "argv",
    [
        ["sweep", "--R", "0.25", "inf"],
        ["sweep", "--v-tol", "-inf"],
        ["augmented", "--delay-ms", "10001"],
        ["augmented", "--u-tol", "0"],
        ["bryson", "--step", "4"],  # beyond joint 0's range
        ["latency", "--seconds", "0"],
        ["latency", "--resolution-ms", "nan"],
        ["sweep", "--lab-port", "0"],
        ["arm", "hover", "--rate-hz", "1e9"],
        ["sweep", "--stdout"],  # rerun: refused (many recordings, one stdout)
        ["sweep", "--R"],
        ["mpc", "--u-max", "nan"],
        ["mpc", "--horizon", "0"],
        ["mpc", "--delay-ms", "40", "-5"],
        ["arm", "delay", "--max-delay-ms", "nan"],
        ["arm", "hover", "--payload-kg", "-1"],
        ["arm", "track", "--move-s", "0"],
        ["arm", "hover", "--q-star", "0,1,1,0,0"],  # five joints
        ["arm", "track", "--q-goal", "0 9 1 0 0 0"],  # the shoulder beyond its range
        ["arm", "payload", "--payload-after-kg", "inf"],
        ["latency", "--band-rad", "nan"],  # the safety envelope: NaN would never trip
        ["arm", "track", "--band-rad", "-0.1"],
        ["sweep", "--velocity-fraction", "2"],
        ["sweep", "--arm-joint", "6"],  # the gripper is not a lesson's plant
        ["sweep", "--arm-joint", "-1"],
        ["sweep", "--payload-kg", "nan"],
        ["sweep", "--start-pose", "0,1,1,0,0,0"],  # six values: the gripper's is missing
        ["sweep", "--start-pose", "0 1 1 0 0 0 inf"],
    ],
    ids=" ".join,
)
def test_other_bad_values_are_refused_the_same_way(argv: list[str]) -> None:
    refused(*run_client(argv))


def test_the_standalone_arm_program_checks_the_same_settings() -> None:
    from client.experiments.arm import cli

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = cli.main(["hover", "--payload-kg", "nan"])
    assert status == 2 and "--payload-kg: 'nan'" in err.getvalue(), err.getvalue()
    assert len(err.getvalue().splitlines()) == 1, err.getvalue()


def test_the_real_program_exits_2_with_one_line() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "client", "sweep", "--rate-hz", "0"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert done.returncode == 2 and done.stdout == "", done
    refused(done.returncode, done.stderr)


def test_the_declarations_defaults_are_the_parsers() -> None:
    """The declaration says what the flag defaults to; the parser must agree."""
    p = client_main.parser()
    for experiment, declared in EXPERIMENTS.items():
        args = p.parse_args(experiment.split())
        for name, s in {**COMMON, **declared}.items():
            value = getattr(args, name)
            if s.default is None and value is None:  # sweep --step: chosen by --arm-joint
                continue
            if s.default is None:  # --R: the lesson's list, each within the range
                assert all(s.in_range(v) for v in value), (experiment, name, value)
            else:
                assert value == s.default, (experiment, name, value, s.default)


def good(s: Setting) -> st.SearchStrategy[Any]:
    assert s.lo is not None and s.hi is not None
    if s.kind is int:
        return st.integers(int(s.lo), int(s.hi))
    return st.floats(s.lo, s.hi, exclude_min=s.lo_open)


def bad(s: Setting) -> st.SearchStrategy[Any]:
    assert s.lo is not None and s.hi is not None
    values: list[Any] = [math.nan, math.inf, -math.inf, s.hi * 2 + 1, 1e300, -1.0, "x"]
    values.append(s.lo if s.lo_open else s.lo - abs(s.lo) - 1e-3)
    if s.kind is int:
        values.append(1.5)
    return st.sampled_from(values)


@st.composite
def command_lines(draw: st.DrawFn) -> tuple[list[str], dict[str, Any], str | None]:
    experiment = draw(st.sampled_from(sorted(EXPERIMENTS)))
    declared = {**COMMON, **EXPERIMENTS[experiment]}
    names = draw(st.lists(st.sampled_from(sorted(declared)), unique=True, max_size=4))
    wrong = draw(st.none() | st.sampled_from(names)) if names else None
    argv, expected = experiment.split(), {}
    for name in names:
        s = declared[name]
        value = draw(bad(s) if name == wrong else good(s))
        argv += [s.flag, repr(value) if isinstance(value, float) else str(value)]
        expected[name] = value
    return argv, expected, None if wrong is None else declared[wrong].flag


@settings(max_examples=EXAMPLES, deadline=None)
@given(command_lines())
def test_generated_command_lines(case: tuple[list[str], dict[str, Any], str | None]) -> None:
    argv, expected, wrong = case
    if wrong is not None:
        assert wrong in refused(*run_client(argv))
        return
    args = client_main.parser().parse_args(argv)  # parsed only: nothing is run
    for name, value in expected.items():
        got = getattr(args, name)
        assert (got == [value]) if isinstance(got, list) else (got == value), (name, got, value)
