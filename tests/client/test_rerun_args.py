"""rerun's own flags on the experiments' command line, read into one trace target."""

from __future__ import annotations

from pathlib import Path

import pytest

from client.__main__ import parser
from client.rerun_args import DEFAULT_URL, Target, target

pytest.importorskip("rerun")


def parse(*flags: str) -> Target | None:
    return target(parser().parse_args(["bryson", *flags]))


def test_each_flag_names_its_target() -> None:
    assert parse() is None and parse("--headless") is None  # no flag: no traces, no viewer
    assert parse("--save", "runs/x") == Target.save(Path("runs/x"))
    assert parse("--connect") == Target("connect", url=DEFAULT_URL)
    served = parse("--serve", "--url", "rerun+http://127.0.0.1:9877/proxy")
    assert served is not None and served.kind == "serve" and served.port == 9877
    assert parse("--spawn") == Target("connect", url=DEFAULT_URL, spawn=True)


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (("--save", "d", "--serve"), "pick one of --save --serve"),
        (("--stdout",), "--stdout is not supported"),
        (("--url", DEFAULT_URL), "--url needs --connect or --serve"),
    ],
)
def test_contradictions_are_one_line_usage_errors(
    flags: tuple[str, ...], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    from client.__main__ import main

    assert main(["bryson", *flags]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1, err
    assert message in err and "Traceback" not in err


def test_the_arm_experiments_take_the_same_flags() -> None:
    args = parser().parse_args(["arm", "hover", "--save", "runs/arm"])
    assert target(args) == Target.save(Path("runs/arm"))
