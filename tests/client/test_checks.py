"""The experiments' check pattern: a check decides `passed` where it is made, states what it
expected in words, and `python -m client`'s exit status follows the failed ones."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from client.experiments.checks import Check, as_dicts, failed, format_failures, format_summary
from client.experiments.report import EXIT_CHECKS_FAILED, exit_status, write_json


def test_near_passes_within_the_tolerance_and_at_its_edge() -> None:
    assert Check.near("settle", 0.52, 0.52, 0.005, "s").passed
    # Tick-quantised figures land on the edge up to rounding: 0.54 − 0.52 = 0.020000000000000018.
    assert Check.near("settle", 0.54, 0.52, 0.02, "s").passed
    assert not Check.near("settle", 0.55, 0.52, 0.02, "s").passed
    assert not Check.near("settle", None, 0.52, 0.02, "s").passed
    assert not Check.near("settle", math.nan, 0.52, 1e9, "s").passed
    c = Check.near("kp", 145.07, 145.1, 0.05)
    assert c.expected == "145.1 ± 0.05" and c.measured == 145.07


def test_bounds_settling_and_equality() -> None:
    assert Check.at_most("p", 3.0, 3.0).passed and not Check.at_most("p", 3.1, 3.0).passed
    assert Check.at_least("n", 1, 1).passed and not Check.at_least("n", 0, 1).passed
    assert not Check.at_most("p", math.inf, 3.0).passed
    assert Check.settles("step", 0.26, 3.0).passed
    assert not Check.settles("step", None, 3.0).passed  # never settled
    assert not Check.settles("step", 0.26, 0.1).passed
    assert Check.never_settles("naive at 80 ms", None).passed
    assert not Check.never_settles("naive at 80 ms", 0.9).passed
    assert Check.equal("violations", 0, 0).passed and not Check.equal("violations", 5, 0).passed


def test_a_check_is_json_and_back() -> None:
    checks = [Check.settles("a", 0.2, 1.0), Check.settles("b", None, 1.0)]
    result = {"checks": as_dicts(checks)}
    again = json.loads(json.dumps(result))
    assert again == result
    assert [c["name"] for c in failed(again)] == ["b"]
    assert set(again["checks"][0]) == {"name", "expected", "measured", "passed", "unit"}


def test_the_failure_block_names_each_failed_check_once() -> None:
    checks = as_dicts([Check.settles("ok", 0.2, 1.0), Check.settles("slow", 2.5, 1.0)])
    block = format_failures("sweep", checks)
    assert block.splitlines() == [
        "sweep: 1 of 2 checks failed",
        "  FAILED slow: expected <= 1 s, measured 2.5 s",
    ]
    assert format_summary(checks) == "checks: 1 of 2 passed (see stderr)"


def test_exit_status_follows_the_checks(capsys: pytest.CaptureFixture[str]) -> None:
    import sys

    passing = {"checks": as_dicts([Check.settles("ok", 0.2, 1.0)])}
    assert exit_status("bryson", passing, sys.stdout) == 0
    out, err = capsys.readouterr()
    assert out == "checks: 1 of 1 passed\n" and err == ""
    failing = {"checks": as_dicts([Check.settles("slow", None, 1.0)])}
    assert exit_status("sweep", failing, sys.stdout) == EXIT_CHECKS_FAILED == 1
    out, err = capsys.readouterr()
    assert "1 of 1 checks failed" in err and "FAILED slow" in err and "FAILED" not in out
    assert exit_status("dry run", {}, sys.stdout) == 0  # nothing checked: nothing failed


def test_json_dash_is_stdout(capsys: pytest.CaptureFixture[str], tmp_path) -> None:  # type: ignore[no-untyped-def]
    write_json("-", {"a": 1})
    assert json.loads(capsys.readouterr().out) == {"a": 1}
    write_json(tmp_path / "sub" / "r.json", {"a": 2})
    assert json.loads((tmp_path / "sub" / "r.json").read_text()) == {"a": 2}


def test_the_json_written_is_strict_json(tmp_path: Path) -> None:
    """A figure that does not exist (a step that never settles: inf) is null, not `Infinity`,
    which `jq` and browsers reject."""
    out = tmp_path / "result.json"
    write_json(out, {"settle_s": math.inf, "rows": [{"peak": math.nan, "K": (1.5, 2.0)}]})

    def refuse(name: str) -> None:
        raise AssertionError(f"not strict JSON: {name}")

    got = json.loads(out.read_text(), parse_constant=refuse)
    assert got == {"settle_s": None, "rows": [{"peak": None, "K": [1.5, 2.0]}]}
