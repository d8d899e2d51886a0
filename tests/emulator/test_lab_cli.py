"""`python -m emulator.lab` in a subprocess against an in-process daemon.

The subprocess is awaited with asyncio (`create_subprocess_exec`), so the daemon in this
test's event loop keeps serving while the command runs.
"""

from __future__ import annotations

import asyncio
import json
import os
import sys

from lockstep import poll_until

from client.lab import LabClient
from emulator.config import TOKEN_ENV
from emulator.io import Daemon
from harness.inprocess import address, daemon
from protocol.compat import timeout

VIRTUAL = ("--plant", "double-integrator", "--clock", "virtual")


async def lab_cli(
    d: Daemon | None, *args: str, env: dict[str, str] | None = None
) -> tuple[int, str, str]:
    """Run the CLI; (exit status, stdout, stderr)."""
    port = address(d)[1] if d is not None else 1  # port 1: nothing listens
    process = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "emulator.lab",
        "--lab-port",
        str(port),
        *args,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
        env={**os.environ, **(env or {})},
    )
    async with timeout(20.0):
        out, err = await process.communicate()
    assert process.returncode is not None
    return process.returncode, out.decode(), err.decode()


async def test_status_prints_a_summary_or_the_raw_reply() -> None:
    async with daemon(*VIRTUAL, "--uplink-latency-ms", "40") as d:
        code, out, err = await lab_cli(d, "status")
        assert code == 0, err
        ip = d.arms[0].ip
        assert f"arm 0     {ip}  error: none" in out
        assert "virtual clock" in out and "modes     idle idle" in out
        assert "uplink    delay 40ms fifo" in out and "downlink  clean" in out
        assert "watchdog  hold after 100 ms" in out and "faults    none" in out
        code, out, _ = await lab_cli(d, "--json", "status")
        reply = json.loads(out)
        assert code == 0 and reply["ok"] and reply["arms"][0]["ip"] == ip


async def test_set_impairment_changes_only_what_is_given() -> None:
    async with daemon(*VIRTUAL) as d:
        arm = d.arms[0]
        code, out, err = await lab_cli(
            d, "set-impairment", "--direction", "uplink", "--delay-ms", "40", "--jitter-ms", "5",
            "--loss-pct", "2",
        )  # fmt: skip
        assert code == 0, err
        assert "uplink    delay 40ms 5ms distribution uniform loss random 2% fifo" in out
        assert arm.uplink.spec.delay_ms == 40 and arm.uplink.spec.loss_pct == 2
        assert arm.downlink.spec.is_clean

        code, out, err = await lab_cli(d, "set-impairment", "--duplicate-pct", "1", "--reorder")
        assert code == 0, err
        assert arm.uplink.spec.delay_ms == 40 and arm.uplink.spec.duplicate_pct == 1
        assert arm.uplink.spec.reorder and arm.downlink.spec.reorder
        assert arm.downlink.spec.delay_ms == 0 and arm.downlink.spec.duplicate_pct == 1

        code, _, err = await lab_cli(
            d, "set-impairment", "--direction", "downlink", "--loss-gemodel", "1", "30"
        )
        assert code == 0, err
        down = arm.downlink.spec
        assert down.loss_model == "gilbert_elliott" and (down.ge_p_pct, down.ge_r_pct) == (1, 30)
        assert (down.ge_loss_bad_pct, down.ge_loss_good_pct) == (100, 0)

        code, out, _ = await lab_cli(d, "set-impairment", "--clean")
        assert code == 0 and arm.uplink.spec.is_clean and arm.downlink.spec.is_clean
        assert out.split() == ["uplink", "clean", "downlink", "clean"]

        code, _, err = await lab_cli(d, "set-impairment", "--loss-pct", "1", "--loss-gemodel", "1")
        assert code == 2 and "choose one loss model" in err
        code, _, err = await lab_cli(d, "set-impairment", "--loss-pct", "120")
        assert code == 2 and "within [0, 100]" in err


async def test_fault_watchdog_reset_advance_and_arm_selection() -> None:
    async with daemon(*VIRTUAL, arms=2) as d:
        second = d.arms[1]
        code, out, err = await lab_cli(
            d, "--arm", second.ip, "fault", "inject", "encoder_bias", "--joint", "2",
            "--bias", "0.05",
        )  # fmt: skip
        assert code == 0, err
        assert "encoder bias j2 0.05" in out
        assert second.firmware.faults.encoder_bias[2] == 0.05
        assert d.arms[0].firmware.faults.encoder_bias[2] == 0.0

        code, out, _ = await lab_cli(
            d, "--arm", "1", "fault", "inject", "free_spin", "--joint", "3"
        )
        assert code == 0 and "free_spin joint(s) [3]" in out
        code, out, _ = await lab_cli(d, "--arm", "1", "fault", "clear", "all")
        assert code == 0 and out.strip() == "faults    none"

        code, out, _ = await lab_cli(d, "--arm", "1", "watchdog", "idle", "--timeout-ms", "80")
        assert code == 0 and "watchdog idle" in out
        assert second.firmware.settings.watchdog_action == "idle"

        code, out, _ = await lab_cli(d, "advance", "0.1")
        assert code == 0 and "ticks 50" in out
        code, out, _ = await lab_cli(d, "timing-reset")
        assert code == 0 and "50 ticks, 0 missed" in out and "timing window reset" in out
        code, out, _ = await lab_cli(d, "--json", "status")
        assert json.loads(out)["timing"]["ticks"] == 0
        code, out, _ = await lab_cli(d, "--arm", "1", "reset")
        assert code == 0

        code, _, err = await lab_cli(d, "payload", "1.0")
        assert code == 1 and "error: payload: the double-integrator plant has no payload" in err
        code, _, err = await lab_cli(d, "--arm", "7", "status")
        assert code == 1 and "index 7 but 2 arm(s)" in err


async def test_subscribe_prints_json_lines() -> None:
    async with daemon(*VIRTUAL) as d, LabClient(*address(d)) as lab:
        command = asyncio.create_task(
            lab_cli(
                d, "subscribe", "--topics", "ticks", "joints", "--rate-hz", "100", "--count", "4"
            )
        )

        async def subscribed() -> bool | None:
            return bool((await lab.status())["subscriptions"]) or None

        await poll_until(subscribed, 10.0, "the CLI to subscribe")
        await lab.advance(0.05)
        code, out, err = await command
    samples = [json.loads(line) for line in out.splitlines()]
    assert code == 0, err
    assert [s["type"] for s in samples] == ["ticks", "joints", "ticks", "joints"]


async def test_token_and_no_lab() -> None:
    async with daemon(*VIRTUAL, "--lab-token", "s3cret") as d:
        code, _, err = await lab_cli(d, "status")
        assert code == 1 and "token" in err
        code, _, err = await lab_cli(d, "--lab-token", "wrong", "status")
        assert code == 1 and "token" in err
        code, _, err = await lab_cli(d, "--lab-token", "s3cret", "status")
        assert code == 0, err
        code, _, err = await lab_cli(d, "status", env={TOKEN_ENV: "s3cret"})
        assert code == 0, err
    code, _, err = await lab_cli(None, "status")
    assert code == 3 and "no lab at 127.0.0.1:1" in err
