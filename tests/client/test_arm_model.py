"""The arm's model from the controller's description: dynamics, linearisation, kinematics."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import astuple
from typing import Any

import numpy as np
import pytest

from client.arm.model import ArmModel, hover_ab, read_description
from client.arm.trajectory import Trajectory
from client.arm.viz import Chain
from client.control import c2d_zoh
from client.driver import ArmDriver
from protocol.description import standard_wxai_v0
from protocol.model import ArmDynamics

Q_STAR = np.array([0.0, 1.0, 1.0, 0.0, 0.0, 0.0])

Emulator = Callable[..., Any]
"""The conftest fixture: `async with emulator(*argv) as daemon`."""


def _flat(value: object) -> list[float]:
    if isinstance(value, list | tuple):
        return [x for item in value for x in _flat(item)]
    return [float(value)]  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def model() -> ArmModel:
    return ArmModel(standard_wxai_v0(), payload_kg=0.2)


def test_hover_linearisation_has_the_manipulator_structure(model: ArmModel) -> None:
    """Finite differences of MuJoCo's dynamics reproduce A = [[0, I], [−M⁻¹G, 0]], B = [0; M⁻¹]."""
    lin = model.linearise(Q_STAR)
    M, G = model.mass_matrix(Q_STAR), model.gravity_gradient(Q_STAR)
    A, B = hover_ab(M, G)
    assert lin.A.shape == (12, 12) and lin.B.shape == (12, 6)
    np.testing.assert_allclose(lin.A, A, atol=1e-6)
    np.testing.assert_allclose(lin.B, B, atol=1e-6)
    np.testing.assert_allclose(lin.u, model.gravity(Q_STAR), atol=1e-9)  # τ* = g(q*)
    assert lin.controllable
    Ad, Bd = lin.discretise(0.01)
    Ad2, Bd2 = c2d_zoh(lin.A, lin.B, 0.01)
    np.testing.assert_array_equal(Ad, Ad2)
    np.testing.assert_array_equal(Bd, Bd2)
    # The shoulder hangs like an inverted pendulum about this pose: A has an unstable pair.
    assert np.max(np.linalg.eigvals(lin.A).real) > 1.0


def test_external_effort_model_carries_only_the_payload(model: ArmModel) -> None:
    """In external_effort mode the firmware cancels its own gravity (and its gradient) at the
    measured pose; what is left in A and u* is the payload it does not know."""
    bare = model.with_payload(0.0)
    lin0 = bare.linearise(Q_STAR, mode="external_effort")
    np.testing.assert_allclose(lin0.A[6:, :6], 0.0, atol=1e-6)
    np.testing.assert_allclose(lin0.u, 0.0, atol=1e-9)
    lin = model.linearise(Q_STAR, mode="external_effort")
    g_payload = model.gravity(Q_STAR) - bare.gravity(Q_STAR)
    np.testing.assert_allclose(lin.u, g_payload, atol=1e-9)
    assert np.abs(lin.A[6:, :6]).max() > 0.1
    G_payload = model.gravity_gradient(Q_STAR) - bare.gravity_gradient(Q_STAR)
    np.testing.assert_allclose(
        lin.A[6:, :6], -np.linalg.solve(model.mass_matrix(Q_STAR), G_payload), atol=1e-6
    )


def test_model_agrees_with_the_firmwares_dynamics() -> None:
    """Without payload and armature the client's M and g are the firmware's (same builder)."""
    desc = standard_wxai_v0()
    mine = ArmModel(desc, 0.0, armature=(0.0,) * 7)
    theirs = ArmDynamics(desc)
    q = np.array([0.3, 0.8, 1.2, -0.4, 0.5, -0.6])
    q7 = np.concatenate([q, [0.0]])
    np.testing.assert_allclose(mine.gravity(q), theirs.gravity(q7)[:6], atol=1e-9)
    np.testing.assert_allclose(mine.mass_matrix(q), theirs.mass_matrix(q7)[:6, :6], atol=1e-9)
    qd, qdd = np.full(6, 0.3), np.linspace(-1, 1, 6)
    np.testing.assert_allclose(
        mine.inverse_dynamics(q, qd, qdd),
        theirs.inverse_dynamics(q7, np.r_[qd, 0.0], np.r_[qdd, 0.0])[:6],
        atol=1e-9,
    )


def test_trajectory_linearisation_matches_the_dynamics(model: ArmModel) -> None:
    """Along a moving reference A carries the Coriolis terms: check A, B against f itself."""
    q, qd, qdd = Q_STAR + 0.1, np.full(6, 0.4), np.full(6, 0.5)
    lin = model.linearise(q, qd, qdd)
    x0 = np.concatenate([q, qd])
    np.testing.assert_allclose(model.dynamics(x0, lin.u)[6:], qdd, atol=1e-9)
    rng = np.random.default_rng(1)
    dx, du = 1e-5 * rng.normal(size=12), 1e-4 * rng.normal(size=6)
    f = model.dynamics(x0 + dx, lin.u + du) - model.dynamics(x0, lin.u)
    np.testing.assert_allclose(f, lin.A @ dx + lin.B @ du, rtol=1e-3, atol=1e-8)
    assert np.abs(lin.A[6:, 6:]).max() > 1e-3  # ∂(C q̇)/∂q̇ ≠ 0 when moving


def test_quintic_reference() -> None:
    traj = Trajectory.quintic(Q_STAR, Q_STAR + 0.5, 2.0, t0=0.5)
    q, qd, _ = traj(0.5)
    np.testing.assert_allclose(q, Q_STAR)
    np.testing.assert_allclose(qd, 0.0)
    q, qd, _ = traj(2.5)
    np.testing.assert_allclose(q, Q_STAR + 0.5)
    np.testing.assert_allclose(qd, 0.0)
    h = 1e-5
    for t in (0.9, 1.5, 2.1):
        (q0, v0, _), (q1, v1, _) = traj(t - h), traj(t + h)
        np.testing.assert_allclose((q1 - q0) / (2 * h), traj(t)[1], atol=1e-6)
        np.testing.assert_allclose((v1 - v0) / (2 * h), traj(t)[2], atol=1e-4)
    np.testing.assert_allclose(traj(1.5)[1], traj.peak_velocity())


def test_chain_is_the_models_kinematics(model: ArmModel) -> None:
    """The rerun arm is placed by the description exactly as MuJoCo places the bodies."""
    chain = Chain.of(model.description)
    q = np.array([0.3, 1.0, 0.8, 0.4, -0.5, 0.7])
    points, tool = chain.forward(q)
    model.mass_matrix(q)  # loads q and runs mj_forward
    for i in range(6):
        np.testing.assert_allclose(points[i], model.data.body(f"link_{i + 1}").xpos, atol=1e-9)
    np.testing.assert_allclose(tool, model.data.body("payload").xpos, atol=1e-9)


async def test_the_description_is_read_over_the_wire(emulator: Emulator) -> None:
    async with emulator("--plant", "wxai", "--clock", "virtual") as daemon:
        driver = ArmDriver(daemon.arms[0].ip)
        await driver.connect()
        try:
            desc = await read_description(driver)
        finally:
            await driver.close()
    # The wire carries float32: the description read back is the standard one to float32 precision.
    standard = standard_wxai_v0()
    for field in ("links", "joints", "joint_limits", "joint_characteristics"):
        got = _flat([astuple(x) for x in getattr(desc, field)])
        want = _flat([astuple(x) for x in getattr(standard, field)])
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)
    assert desc.tool_frame == standard.tool_frame
    a = ArmModel(desc, 0.2).mass_matrix(Q_STAR)
    np.testing.assert_allclose(a, ArmModel(standard, 0.2).mass_matrix(Q_STAR), rtol=1e-5)
