"""Faults and restarts, each ending in a documented state with a clear message.

* A client killed mid-move: while its TCP connection is up the watchdog decides (default
  `hold`: the last input goes on being applied, like firmware 1.11; `idle` / `error` after
  `--watchdog-ms`); once the process dies the kernel closes TCP and every joint idles.
* The emulator killed and restarted: the client (`soak.reconnect`) reconnects and reports
  the gap; its record up to the fault is complete.
* The lab: a non-loopback bind without a token refuses to start; with one, a missing or
  wrong token is refused.
* The disk filling up under the trace writer (a 280 KiB tmpfs, about three runs): the
  experiment keeps controlling with unchanged figures and says which runs were not saved;
  every run saved before the disk filled is complete in the target, and the process exits.
"""

from __future__ import annotations

from typing import Any

import pytest

from emulator.config import ConfigError
from emulator.config import load as load_config
from soak import faults

NO_MOUNT = faults.can_mount()


@pytest.mark.parametrize("watchdog", ["hold", "error"])
def test_a_client_killed_mid_move(watchdog: str) -> None:
    # 400 ms: a loaded machine can pause the client's own 100 Hz loop for 100 ms.
    out = faults.client_killed("armdriver", watchdog, watchdog_ms=400.0, freeze_s=0.9)
    print(out)
    assert out["moving_rad_s"] > 0.1
    frozen, killed = out["frozen"], out["killed"]
    assert frozen["tcp_connected"]
    if watchdog == "hold":
        # The documented hazard: a frozen client's last velocity command is still applied.
        assert frozen["effective_mode"] == "velocity" and frozen["error_state"] == "none"
        assert frozen["q0_moved_rad"] > 0.05
    else:
        assert frozen["effective_mode"] == "idle"
        assert frozen["error_state"] == "joint_command_failed"
        assert "No robot input for 400 ms (watchdog)" in out["controller_log"]
    assert killed["seconds_to_notice"] < 1.0
    assert killed["modes"] == ["idle"] and killed["endpoint"] is None
    assert abs(killed["q0_drift_after_rad"]) < 0.05
    assert "driver connection lost" in out["controller_log"]
    assert killed["error_state"] == ("none" if watchdog == "hold" else "joint_command_failed")


def test_the_emulator_killed_and_restarted() -> None:
    # 5 s: the restarted daemon takes 1.4-1.6 s to serve here (numba loads its compiled
    # loops), so the client holds on for about 2 s after it, not the 0 s a 3 s run left.
    out = faults.emulator_restart(seconds=5.0, kill_at_s=1.0, down_s=0.4)
    print(out)
    assert out["output_ids_increasing_before_kill"]
    assert out["ticks_before_kill"] >= 0.9 * out["expected_ticks_before_kill"]
    assert len(out["gaps"]) == 1
    gap = out["gaps"][0]
    assert gap["controller_restarted"] and gap["first_output_id"] <= 2
    assert 0.4 < gap["seconds"] < 10.0  # down 0.4 s, plus the daemon's start and the retries
    assert "lost (no output for 250 ms)" in gap["message"]
    assert out["ticks_after_restart_with_output"] > 20


def test_lab_token_and_bind_address_rules() -> None:
    out = faults.lab_rules()
    print(out)
    assert out["no_token"]["exit_code"] != 0
    assert "needs --lab-token" in out["no_token"]["stderr"]
    with_token = out["with_token"]
    assert with_token["missing"] == (False, "token: missing or wrong lab token")
    assert with_token["wrong"] == (False, "token: missing or wrong lab token")
    assert with_token["right"] == (True, "")


LAB_HOSTS = [
    ("127.0.0.1", True),
    ("localhost", True),
    ("::1", True),
    ("0.0.0.0", False),
    ("192.168.1.10", False),
    ("example.invalid", False),
]


@pytest.mark.parametrize(("host", "allowed"), LAB_HOSTS)
def test_which_lab_hosts_need_a_token(
    host: str, allowed: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("INERVE_LAB_TOKEN", raising=False)
    if allowed:
        assert load_config(["--lab-host", host]).lab_token is None
    else:
        with pytest.raises(ConfigError, match="needs --lab-token"):
            load_config(["--lab-host", host])
        assert load_config(["--lab-host", host, "--lab-token", "t"]).lab_token == "t"
        monkeypatch.setenv("INERVE_LAB_TOKEN", "from-env")
        assert load_config(["--lab-host", host]).lab_token == "from-env"


RUNS = 6
TICKS = 300  # soak.faults._step_runs


@pytest.fixture(scope="module")
def disk_full() -> dict[str, Any]:
    if NO_MOUNT is not None:
        pytest.skip(f"disk-full: {NO_MOUNT}")
    out = faults.disk_full_isolated(runs=RUNS, close_timeout_s=5.0, exit_timeout_s=10.0)
    print(out)
    return out


def test_the_experiment_keeps_controlling_when_the_disk_fills(disk_full: dict[str, Any]) -> None:
    assert disk_full["settle_s"] == [0.52] * RUNS, "the figures do not depend on the trace writer"
    assert disk_full["close"].startswith("returned"), disk_full["close"]
    unsaved = [m for m in disk_full["messages"] if "not saved" in m]
    assert unsaved, f"the disk never filled, or nobody said so: {disk_full['messages']}"
    assert all("No space left on device" in m for m in unsaved), unsaved
    assert disk_full["exited"], "the process could not exit after its disk filled"


def test_traces_recorded_before_the_disk_filled_are_kept(disk_full: dict[str, Any]) -> None:
    kept = disk_full["recordings_in_target"]
    assert isinstance(kept, list), kept
    runs = sorted(int(r.split("/")[1]) - 1 for r in kept)  # hardening/<n from 1>/<uuid>
    unsaved = sum("not saved" in m for m in disk_full["messages"])
    # Every run up to the fault is in the target, each with every tick it recorded.
    assert len(runs) >= 2 and runs == list(range(RUNS - unsaved)), (runs, unsaved)
    assert sorted(disk_full["samples_in_target"].values()) == [TICKS] * len(runs)
    files = [f"traces/hardening-{k + 1:03d}-run{k}.rrd" for k in runs]
    assert disk_full["left_on_disk"] == files, "one whole file per run, no partial left behind"
