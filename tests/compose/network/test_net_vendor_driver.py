"""The unmodified vendor driver (trossen_arm 1.11.0) in one container, the emulator in another.

`wxai` is the MuJoCo WidowX AI on the realtime clock: the driver configures it as it would
configure hardware (TCP 50001, UDP 50000 on the container's own address) and moves it.
"""

from __future__ import annotations

import time

import pytest
import trossen_arm as ta

pytestmark = pytest.mark.compose

POSE = [0.3, 0.8, 0.8, 0.2, -0.2, 0.3]


def test_vendor_driver_configures_and_moves_the_arm(wxai_ip: str) -> None:
    driver = ta.TrossenArmDriver()
    driver.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_follower, wxai_ip, True, 5.0)
    try:
        assert driver.get_is_configured()
        assert driver.get_error_information() == "No error"
        tolerance = [lim.position_tolerance for lim in driver.get_joint_limits()]
        driver.set_all_modes(ta.Mode.position)
        t0 = time.monotonic()
        driver.set_arm_positions(POSE, 2.0, True)
        assert time.monotonic() - t0 >= 2.0  # blocking: the driver ran the whole trajectory
        deadline = time.monotonic() + 3.0
        while True:
            q = driver.get_arm_positions()
            errors = [abs(q[j] - POSE[j]) for j in range(len(POSE))]
            if all(e <= tolerance[j] for j, e in enumerate(errors)):
                break
            assert time.monotonic() < deadline, f"|q - goal| = {errors}, tolerance {tolerance}"
            time.sleep(0.05)
        print(f"vendor driver on {wxai_ip}: |q - goal| = {[round(e, 4) for e in errors]}")
        assert driver.get_error_information() == "No error"
        driver.set_all_modes(ta.Mode.idle)
    finally:
        driver.cleanup()
