"""The client's exit status, which CI gates on: 3 when nothing answers, with one line; 1 when
the experiment ran and one of its own checks failed; and the help CI's users read."""

from __future__ import annotations

import argparse
import asyncio
import json
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

import client.__main__ as client_main
from client.driver import ConnectionLost
from client.experiments import report
from hostio.ports import free_port


@pytest.mark.parametrize(
    "argv",
    [
        ["sweep", "--lab-port", "{port}"],  # the emulator's lab: nobody there
        ["latency", "--target", "hardware", "--host", "127.0.0.254"],  # no controller there
    ],
    ids=["no lab", "no controller"],
)
def test_nothing_answering_is_exit_3_with_one_line(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [a.format(port=free_port()) for a in argv]
    assert client_main.main(argv) == report.EXIT_UNREACHABLE == 3
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith("python -m client: error: "), err


def test_a_controller_that_stops_answering_mid_run_is_exit_3_with_one_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The host loop raises ConnectionLost when the outputs stall (a killed emulator, a pulled
    cable, a starved host): the session has held and idled what it could; the command says so
    in one line, not a traceback."""

    def run() -> int:
        raise ConnectionLost("no output from 127.0.0.9 for 51 host ticks (from tick 415)")

    assert report.one_line_errors("inerve-client", run) == 3
    err = capsys.readouterr().err
    assert err == (
        "inerve-client: error: the controller stopped answering: "
        "no output from 127.0.0.9 for 51 host ticks (from tick 415)\n"
    )


# --- exit 1: the experiment ran, and one of its own checks failed ----------------------------

VIRTUAL = ("--plant", "double-integrator", "--clock", "virtual")


async def run_cli(daemon: Any, *argv: str) -> int:
    """The CLI on its own event loop (a thread), so this loop keeps serving the daemon."""
    host, (lab_host, lab_port) = daemon.arms[0].ip, daemon.lab_address
    target = ["--host", host, "--lab-host", lab_host, "--lab-port", str(lab_port)]
    return await asyncio.to_thread(client_main.main, [*argv, *target, "--no-progress"])


async def test_a_sweep_whose_settling_is_out_of_tolerance_exits_1(
    emulator: Callable[..., Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The aggressive gain settles the 0.05 rad step in 0.24 s (the lesson's figure); asked to
    settle within 0.1 s, which no design on an 8 rad/s²-class step does, the sweep fails its
    own check: exit 1, the failed check on stderr, the table and the JSON still written."""
    out = tmp_path / "sweep.json"
    async with emulator(*VIRTUAL) as daemon:
        code = await run_cli(daemon, "sweep", "--R", str(1 / 1024), "--settle-max-s", "0.1",
                             "--json", str(out))  # fmt: skip
    assert code == 1
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    result = json.loads(out.read_text())
    bad = [c for c in result["checks"] if not c["passed"]]
    assert [c["name"] for c in bad] == ["R = 0.000976562: the step settles (1 %)"]
    assert bad[0]["measured"] == pytest.approx(0.24) and bad[0]["expected"] == "<= 0.1 s"
    # The other checks held: the settling is the model's, the divergence at the analytic 30 ms.
    assert len(result["checks"]) == 3
    assert "sweep: 1 of 3 checks failed" in captured.err
    assert "FAILED R = 0.000976562: the step settles (1 %): expected <= 0.1 s, measured 0.24 s" in (
        captured.err
    )
    assert "FAILED" not in captured.out
    assert "0.24s" in captured.out and "checks: 2 of 3 passed" in captured.out  # the table


async def test_bryson_passes_every_checkpoint_and_writes_pure_json_to_stdout(
    emulator: Callable[..., Any], capsys: pytest.CaptureFixture[str]
) -> None:
    async with emulator(*VIRTUAL) as daemon:
        code = await run_cli(daemon, "bryson", "--json", "-")
    captured = capsys.readouterr()
    assert code == 0, captured.err
    result = json.loads(captured.out)  # stdout is the JSON and nothing else
    checks = {c["name"]: c for c in result["checks"]}
    assert all(c["passed"] for c in checks.values()), checks
    for name in (
        "checkpoint 02: Q and R × 10 leave K unchanged (max |K' − K| / max |K|)",
        "delay phase 360 · 2 Hz · 100 ms",
        "delay phase 360 · 1 Hz · 250 ms",
        "aliasing: 18 Hz seen at 30 Hz",
        "settling over the socket as the lesson's",
        "critical delay as the lesson's",
    ):
        assert name in checks
    assert checks["delay phase 360 · 2 Hz · 100 ms"]["measured"] == pytest.approx(72.0)
    assert checks["settling over the socket as the lesson's"]["measured"] == pytest.approx(0.52)
    # The table and the status lines went to stderr.
    assert "Bryson's rule" in captured.err and "checks: 13 of 13 passed" in captured.err


async def test_augmented_and_latency_state_their_checks(
    emulator: Callable[..., Any], tmp_path: Path
) -> None:
    async with emulator(*VIRTUAL) as daemon:
        assert await run_cli(daemon, "augmented", "--json", str(tmp_path / "a.json")) == 0
        assert await run_cli(daemon, "latency", "--seconds", "0.5",
                             "--json", str(tmp_path / "l.json")) == 0  # fmt: skip
    augmented = json.loads((tmp_path / "a.json").read_text())
    names = [c["name"] for c in augmented["checks"]]
    assert names[2] == "naive gain at ρ = 1.034" and all(c["passed"] for c in augmented["checks"])
    latency = json.loads((tmp_path / "l.json").read_text())
    assert [c["name"] for c in latency["checks"]] == ["replies received"]


# --- every option says what it is, in which unit, and its default ------------------------------

UNIT = re.compile(
    r"(\brad\b|rad/s|rad/s²|\bms\b|\bs\b|\bHz\b|\bkg\b|ticks?\b|fraction|index|"
    r"LQR command weight|port\b)"
)
"""The units the client's numbers come in (R is a weight, a port a port)."""


def options() -> list[tuple[str, argparse.Action]]:
    found: list[tuple[str, argparse.Action]] = []

    def walk(p: argparse.ArgumentParser, path: str) -> None:
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sub in a.choices.items():
                    walk(sub, f"{path} {name}".strip())
            elif a.option_strings and a.dest != "help":
                found.append((path, a))

    walk(client_main.parser(), "")
    return found


def test_every_option_has_help_with_its_unit_and_default() -> None:
    seen = options()
    assert len(seen) > 100  # every sub-command's options, the arm's included
    for path, a in seen:
        flag = f"{path} {a.option_strings[-1]}"
        assert a.help, flag
        numeric = a.type in (int, float) or getattr(a.type, "__name__", "") in (
            "rate_hz", "lab_port", "R", "q_tol", "v_tol", "u_tol", "step", "delay_ms", "seconds",
            "resolution_ms", "settle_max_s", "settle_tol_s",
        ) or a.dest in ("start_pose", "q_star", "q_goal")  # fmt: skip
        if numeric:
            assert UNIT.search(a.help), flag
        if a.default not in (None, False):
            assert "default" in a.help, flag


def test_mpc_dry_run_prints_its_plan(capsys: pytest.CaptureFixture[str]) -> None:
    """`mpc --dry-run` has a plan of its own (it used to fall through to bryson's and crash)."""
    assert client_main.main(["mpc", "--dry-run", "--json", "-"]) == 0
    plan = json.loads(capsys.readouterr().out)
    assert plan["experiment"] == "mpc" and plan["runs"] == 13 and plan["u_max"] == 8.0
