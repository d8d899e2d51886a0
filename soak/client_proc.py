"""`python -m soak.client_proc`: a driver moving joint 0 in velocity mode until it is killed.

`--driver armdriver` (this project's asyncio driver, 100 Hz loop) or `--driver vendor` (the
unmodified `trossen_arm` driver, whose own thread streams the inputs). It prints one JSON
line once the move is under way, then keeps commanding for at most `--seconds` (bounded).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time

VELOCITY = 0.2
"""rad/s on joint 0: under the `hold` watchdog a frozen client leaves the joint moving."""


async def armdriver(ip: str, seconds: float) -> None:
    from client.driver import ArmDriver
    from protocol.wire import JointInput, Mode, RobotInput

    driver = ArmDriver(ip)
    await driver.connect(clear_error=True)
    await driver.set_modes((Mode.VELOCITY,) * 7)
    command = RobotInput(
        tuple(JointInput.velocity_command(VELOCITY if j == 0 else 0.0) for j in range(7))
    )
    end = time.monotonic() + seconds
    announced = False
    while time.monotonic() < end:
        driver.send(command)
        await asyncio.sleep(0.01)
        if not announced and driver.stats.received > 20:
            print(json.dumps({"moving": True, "driver": "armdriver"}), flush=True)
            announced = True


def vendor(ip: str, seconds: float) -> None:
    import trossen_arm as ta

    driver = ta.TrossenArmDriver()
    driver.configure(ta.Model.wxai_v0, ta.StandardEndEffector.wxai_v0_follower, ip, True, 5.0)
    driver.set_all_modes(ta.Mode.velocity)
    driver.set_all_velocities([VELOCITY, 0, 0, 0, 0, 0, 0], 0.0, False)
    print(json.dumps({"moving": True, "driver": "vendor"}), flush=True)
    time.sleep(seconds)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m soak.client_proc", description=__doc__)
    p.add_argument("--ip", required=True)
    p.add_argument("--driver", choices=("armdriver", "vendor"), default="armdriver")
    p.add_argument("--seconds", type=float, default=30.0)
    args = p.parse_args(argv)
    if args.driver == "vendor":
        vendor(args.ip, min(args.seconds, 60.0))
    else:
        asyncio.run(armdriver(args.ip, min(args.seconds, 60.0)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
