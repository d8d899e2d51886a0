"""How one arm is put together from its configuration: plant, firmware, links.

The plant constants here are the emulator's choices where the vendor is silent: the real
joints' dry friction a little above the calibrated term, some viscous damping, and rotor
armature, so that compensation never overshoots friction and a released joint settles.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from protocol.description import ArmDescription, standard_wxai_v0
from protocol.lab import ImpairmentSpec
from protocol.model import PlantExtras
from protocol.wire import JointCharacteristic

from ..config import ArmConfig, DaemonConfig
from .arm import ArmCore, Datagram
from .configuration import FirmwareSettings
from .events import Event
from .firmware import Firmware
from .impairment import ImpairedLink
from .plants import DoubleIntegratorPlant, FirmwareDynamics, MujocoPlant, UnitInertia

STICTION_MARGIN = 1.1
STICTION_FLOOR = (0.01, 0.01, 0.01, 0.01, 0.01, 0.01, 0.3)
ARM_DAMPING = (0.05, 0.05, 0.05, 0.02, 0.02, 0.02, 5.0)
"""Unmodelled viscous friction of the real joints (N·m·s/rad; N·s/m for the gripper)."""
ARMATURE = (0.02, 0.02, 0.02, 0.004, 0.004, 0.004, 20.0)
"""Rotor inertia reflected through the gears (kg·m²; kg for the gripper)."""


def wxai_extras(boot: ArmDescription, payload_kg: float, rate_hz: float) -> PlantExtras:
    """What the real arm has and the controller's description does not."""
    chars = boot.joint_characteristics
    return PlantExtras(
        payload_kg=payload_kg,
        # True dry friction a little above the calibrated term (calibration is never exact),
        # so that compensation never overshoots friction and a released joint settles.
        frictionloss=tuple(
            STICTION_MARGIN * max(c.friction_constant_term, 0.0) + STICTION_FLOOR[j]
            for j, c in enumerate(chars)
        ),
        # Bearings and gears damp a little more than the calibrated (zero) viscous term:
        # without it a perfectly friction-compensated joint would coast forever.
        damping=tuple(c.friction_viscous_coef + b for c, b in zip(chars, ARM_DAMPING, strict=True)),
        armature=ARMATURE,
        timestep_s=1.0 / (2 * rate_hz),
    )


def build_arm(
    cfg: ArmConfig,
    daemon: DaemonConfig,
    index: int,
    events: deque[Event] | None = None,
    now: float = 0.0,
) -> ArmCore:
    """One arm from its configuration: the plant, the firmware's model of it, the links."""
    boot = standard_wxai_v0(cfg.end_effector)
    settings = FirmwareSettings(
        rate_hz=daemon.rate_hz,
        firmware=daemon.firmware,
        watchdog_action=daemon.watchdog,
        watchdog_timeout_s=daemon.watchdog_ms / 1e3,
    )
    rng = np.random.default_rng(np.random.SeedSequence([daemon.seed, index, 1]))
    plant: Any
    if cfg.plant == "double-integrator":
        # A unit inertia per joint: no gravity, no friction, effort is acceleration.
        neutral = JointCharacteristic(1.0, 0.01, 0.0, 0.0, 0.0, 0.0)
        boot = boot.__class__(
            **{**boot.__dict__, "joint_characteristics": (neutral,) * boot.num_joints}
        )
        plant = DoubleIntegratorPlant()
        factory: Any = lambda _desc: UnitInertia()  # noqa: E731
    else:
        coulomb = np.array([c.friction_coulomb_coef for c in boot.joint_characteristics])
        extras = wxai_extras(boot, cfg.payload_kg, daemon.rate_hz)
        plant = MujocoPlant(boot, extras, coulomb_coef=coulomb)
        factory = FirmwareDynamics
    firmware = Firmware(boot, plant, factory, settings, rng, now=now, factory_ip=cfg.ip)
    uplink, downlink = make_links(daemon.seed, index, cfg.uplink, cfg.downlink)
    queue = deque() if events is None else events
    adopt = daemon.udp_endpoint == "source"
    arm = ArmCore(index, cfg.ip, firmware, uplink, downlink, queue, adopt_source=adopt)
    if daemon.clock == "realtime":  # virtual time moves only on `advance`: replies wait for none
        arm.reply_delay_s = daemon.reply_delay_us * 1e-6
    return arm


def make_links(
    seed: int, arm_index: int, uplink: ImpairmentSpec, downlink: ImpairmentSpec
) -> tuple[ImpairedLink[Datagram], ImpairedLink[Datagram]]:
    """Independent, reproducible random streams per arm and direction."""
    seq = np.random.SeedSequence([seed, arm_index])
    up_seed, down_seed = seq.spawn(2)
    return (
        ImpairedLink[Datagram](uplink, np.random.default_rng(up_seed)),
        ImpairedLink[Datagram](downlink, np.random.default_rng(down_seed)),
    )
