"""A vendor-driver battery run by an *older* trossen_arm (1.9 or 1.10) in its own interpreter.

One environment holds one trossen_arm, so the interop test runs this file with the Python of
`.venv-driver-1.X` and reads one JSON object from its stdout. Usage: `python
older_driver_battery.py IP`. Only the vendor module and the standard library are imported.
"""

from __future__ import annotations

import importlib.metadata
import json
import math
import sys
import time

import trossen_arm as ta

POSE = [0.3, 0.8, 0.8, 0.2, -0.2, 0.3]


def battery(ip: str) -> dict[str, object]:
    driver = ta.TrossenArmDriver()
    out: dict[str, object] = {"driver": importlib.metadata.version("trossen_arm")}
    driver.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_follower, ip, False, 5.0)
    out["controller"] = driver.get_controller_version()
    limits = driver.get_joint_limits()
    out["limits"] = [
        [j.position_min, j.position_max, j.position_tolerance, j.velocity_max, j.effort_max]
        for j in limits
    ]
    params = driver.get_motor_parameters()
    out["position_kp"] = [p[ta.Mode.position].position.kp for p in params]
    out["effort_corrections"] = list(driver.get_effort_corrections())
    out["modes"] = [int(m) for m in driver.get_modes()]

    driver.set_all_modes(ta.Mode.position)
    driver.set_arm_positions(POSE, 2.0, True)
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        if max(abs(v) for v in driver.get_arm_velocities()) < 1e-3:
            break
        time.sleep(0.01)
    out["reached"] = [p - g for p, g in zip(driver.get_arm_positions(), POSE, strict=True)]
    out["tolerances"] = [j.position_tolerance for j in limits[:6]]

    driver.set_joint_position(0, math.nan, 0.0, False)
    message = ""
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and not message:
        try:
            driver.get_all_positions()
            time.sleep(0.005)
        except RuntimeError as exc:
            message = str(exc)
    out["nan_error"] = message
    driver.cleanup()
    driver.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_follower, ip, True, 5.0)
    out["after_clear"] = driver.get_error_information()
    driver.cleanup()
    return out


if __name__ == "__main__":
    print(json.dumps(battery(sys.argv[1])))
