"""Configuration writes the firmware must refuse without losing anything."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from emulator.config import load
from emulator.core.assemble import build_arm
from emulator.core.configuration_channel import handle_tcp
from protocol.wire import (
    ConfigurationAddress,
    ErrorState,
    GetConfigurationRequest,
    SetConfigurationRequest,
    StatusReply,
)

A = ConfigurationAddress


@pytest.fixture
def arm():  # type: ignore[no-untyped-def]
    cfg = load(["--plant", "wxai", "--payload-kg", "0", "--arm-ip", "127.0.0.1"])
    return build_arm(cfg.arms[0], cfg, 0)


def bad_values(desc):  # type: ignore[no-untyped-def]
    links = list(desc.links)
    links[2] = replace(links[2], mass=math.nan)
    limits = list(desc.joint_limits)
    limits[0] = replace(limits[0], position_min=2.0, position_max=-2.0)
    chars = list(desc.joint_characteristics)
    chars[1] = replace(chars[1], effort_correction=0.0)
    ee = replace(desc.end_effector, palm=replace(desc.end_effector.palm, mass=-1.0))
    return {
        "nan link mass": (A.LINKS, tuple(links)),
        "inverted limits": (A.JOINT_LIMITS, tuple(limits)),
        "zero effort correction": (A.JOINT_CHARACTERISTICS, tuple(chars)),
        "negative palm mass": (A.END_EFFECTOR, ee),
    }


@pytest.mark.parametrize(
    "case", ["nan link mass", "inverted limits", "zero effort correction", "negative palm mass"]
)
def test_a_poisonous_value_is_refused_and_changes_nothing(arm, case) -> None:  # type: ignore[no-untyped-def]
    fw = arm.firmware
    address, value = bad_values(fw.config.desc)[case]
    before = fw.config.get(address, fw.error_state)
    reply = handle_tcp(fw, SetConfigurationRequest(address, value), 0.0)
    assert isinstance(reply, StatusReply) and reply.error_state == ErrorState.NONE
    after = handle_tcp(fw, GetConfigurationRequest(address), 0.0)
    assert after.value == before
    assert fw.stats.rejected_configurations == 1
    assert "refused" in fw.log_text()
    for k in range(50):  # the loop keeps running on finite numbers
        fw.tick(k * 0.002)
    assert np.isfinite(fw.plant.q).all()


def test_rewriting_the_same_body_keeps_the_models_a_new_body_rebuilds_them(arm) -> None:  # type: ignore[no-untyped-def]
    """Every driver's configure() writes the end effector it was given; the models are
    rebuilt only when the body really changes (a rebuild costs milliseconds of the loop)."""
    fw = arm.firmware
    dynamics, model = fw.dynamics, fw.plant.model
    same = fw.config.desc.end_effector
    handle_tcp(fw, SetConfigurationRequest(A.END_EFFECTOR, same), 0.0)
    assert fw.dynamics is dynamics and fw.plant.model is model
    heavier = replace(same, palm=replace(same.palm, mass=same.palm.mass + 0.1))
    handle_tcp(fw, SetConfigurationRequest(A.END_EFFECTOR, heavier), 0.0)
    assert fw.dynamics is not dynamics and fw.plant.model is not model
    assert fw.config.desc.end_effector == heavier
