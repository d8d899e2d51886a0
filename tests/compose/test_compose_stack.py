"""docker/compose.yaml, driven from the host: every test crosses a container boundary.

One project per module (see the `stack` fixture and compose_harness.py): `emulator` (the
lesson's double integrator, virtual clock) and `wxai` (the MuJoCo arm, realtime) are up and
healthy before the first test, and everything is taken down after the last — also on failure.
The `published` profile's `arm` and `viewer` come up last, on a loopback address of their own.
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from compose_harness import Stack

pytestmark = [pytest.mark.compose, pytest.mark.slow, pytest.mark.timeout(1800)]

PUBLISHED = ("test", "published")
BIN = Path(sys.executable).parent  # the host's venv: its inerve-lab

LESSON = {  # R: (K, settle_s, peak_u, critical_delay_ms), as printed in the lesson
    0.25: ((38.2, 8.9), 1.05, 1.9, 120),
    0.015625: ((145.1, 18.5), 0.52, 7.3, 60),
    0.0009765625: ((503.9, 40.5), 0.24, 25.2, 30),
}
ROW = re.compile(
    r"^\s*(?P<R>[\d.e-]+)\s+\(\s*(?P<kp>[\d.]+),\s*(?P<kd>[\d.]+)\)\s+(?P<settle>[\d.]+)s"
    r"\s+(?P<peak>[\d.]+)\s+[\d.]+\s+[\d.]+\s+(?P<crit>\d+) ms\s+(?P<analytic>\d+) ms\s*$",
    re.MULTILINE,
)


def test_client_container_prints_the_lesson_table(stack: Stack, tmp_path: Path) -> None:
    """The `client` service's own command (the sweep, virtual clock) against `emulator`."""
    out = tmp_path / "out"
    out.mkdir()
    out.chmod(0o777)  # the client runs as an unprivileged user of its own
    done = stack.run(
        "run",
        "--rm",
        "-T",
        "--no-deps",
        "-v",
        f"{out}:/out",
        "client",
        env={"CLIENT_ARGS": "--json /out/sweep.json"},
        timeout_s=600,
    )
    print(done.stdout)
    printed = {float(m["R"]): m for m in ROW.finditer(done.stdout)}
    assert set(printed) == set(LESSON), f"the table rows, in:\n{done.stdout}\n{done.stderr}"
    rows = {row["R"]: row for row in json.loads((out / "sweep.json").read_text())["rows"]}
    for r, (K, settle, peak, critical) in LESSON.items():
        row = rows[r]
        assert tuple(round(k, 1) for k in row["K"]) == K
        assert round(row["settle_s"], 2) == settle
        assert round(row["peak_u"], 1) == peak
        assert row["critical_delay_ms"] == critical
        line = printed[r]
        assert (float(line["kp"]), float(line["kd"])) == K
        assert (float(line["settle"]), float(line["peak"])) == (settle, peak)
        assert int(line["crit"]) == int(line["analytic"]) == critical


def test_in_network_suite_passes(stack: Stack) -> None:
    """The `test` service's own command: network/ (vendor driver, lab, arms) in the network."""
    done = stack.run("run", "--rm", "-T", "--no-deps", "test", check=False, timeout_s=600)
    print(done.stdout)
    assert done.returncode == 0, f"in-network pytest failed:\n{done.stdout}\n{done.stderr}"
    summary = done.stdout.strip().splitlines()[-1]
    passed = re.search(r"(\d+) passed", summary)
    assert passed and int(passed[1]) >= 4, summary
    assert "skipped" not in summary and "error" not in summary, summary


def test_emulator_restart_is_reported_and_recovered(stack: Stack) -> None:
    """A client streaming to `emulator` sees it stop (ConnectionLost) and comes back to it."""
    probe = stack.start(
        "run",
        "--rm",
        "-T",
        "--no-deps",
        "test",
        "python",
        "tests/compose/network/recovery_probe.py",
        "--host",
        "emulator",
    )
    try:
        probe.wait_for("STREAMING", timeout_s=120)
        stack.run("stop", "--timeout", "5", "emulator", timeout_s=60)
        lost = probe.wait_for("LOST", timeout_s=30)
        assert "ConnectionLost" in lost or "TimeoutError" in lost, lost
        stack.run("start", "emulator", timeout_s=60)
        probe.wait_for("RECOVERED", timeout_s=90)
        assert probe.finish(timeout_s=60) == 0, probe.text
    finally:
        print(probe.text)
    stack.wait_healthy("emulator")


def test_scaled_emulators_each_serve_an_arm(stack: Stack) -> None:
    """`--scale emulator=2`: two controllers behind one service name, each on its own address."""
    stack.run("up", "-d", "--no-recreate", "--scale", "emulator=2", "emulator", timeout_s=300)
    stack.wait_healthy("emulator", count=2)
    done = stack.run(
        "run",
        "--rm",
        "-T",
        "--no-deps",
        "-e",
        "EXPECT_ARMS=2",
        "test",
        "python",
        "-m",
        "pytest",
        "-m",
        "compose",
        "-p",
        "no:cacheprovider",
        "tests/compose/network/test_net_arms.py",
        check=False,
        timeout_s=300,
    )
    print(done.stdout)
    assert done.returncode == 0, f"{done.stdout}\n{done.stderr}"
    summary = done.stdout.strip().splitlines()[-1]
    assert "passed" in summary and "skipped" not in summary, summary


@pytest.fixture(scope="module")
def published(stack: Stack) -> str:
    """Profile `published` up (`arm` healthy, `viewer` started); its PUBLISH_IP."""
    stack.run("up", "-d", "arm", "viewer", profiles=PUBLISHED, timeout_s=300)
    stack.wait_healthy("arm", profiles=PUBLISHED)
    return stack.publish_ip


def test_published_ports_reach_the_arm_lab_and_viewer_from_the_host(
    stack: Stack, published: str
) -> None:
    """What Docker Desktop users get: the arm's lab and the viewer on the host's address."""
    lab = subprocess.run(
        [str(BIN / "inerve-lab"), "--lab-host", published, "--lab-token", stack.token, "status"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert lab.returncode == 0, lab.stderr
    assert lab.stdout.startswith("emulator  realtime clock"), lab.stdout
    # The viewer's web server is not health-checked: connection refused until it listens.
    deadline = time.monotonic() + 60
    while True:
        try:
            with urllib.request.urlopen(f"http://{published}:9090/", timeout=5) as page:
                assert page.status == 200 and b"<html" in page.read().lower()
                break
        except OSError as exc:
            assert time.monotonic() < deadline, f"web viewer on {published}:9090: {exc}"
            time.sleep(0.5)
    with socket.create_connection((published, 9876), timeout=10):
        pass  # the gRPC proxy clients send to (rerun+http://PUBLISH_IP:9876/proxy)
    # ... and the project's containers reach the same proxy by name, on the internal network.
    probe = "import socket; socket.create_connection(('viewer', 9876), 10).close()"
    stack.run("run", "--rm", "-T", "--no-deps", "test", "python", "-c", probe, timeout_s=120)


def test_vendor_driver_on_the_host_drives_the_published_arm(published: str) -> None:
    """`ip_address:=127.0.0.1` for ROS 2, LeRobot or the vendor's demos on a Docker Desktop."""
    ta = pytest.importorskip("trossen_arm")
    driver = ta.TrossenArmDriver()
    try:
        driver.configure(
            ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_follower, published, True, 5.0
        )
        assert driver.get_is_configured()
        assert len(driver.get_arm_positions()) == 6
    finally:
        driver.cleanup()
