"""The safety envelope and the host-side command FIFO: pure checks, then a gain × 20 on the
emulator stopped before it leaves the band."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from client.experiments.lesson import bryson_design
from client.experiments.session import Session
from client.joint_control import CommandFifo, zero_effort
from client.lab import LabClient
from client.safety import DEFAULT_BAND_RAD, Envelope
from protocol.wire import JointInput, JointLimit, RobotInput

LIMIT = JointLimit(-3.14, 3.14, 0.2, 6.28, 0.0, 27.0, 5.4)


def oscillation(rho: float, n: int = 400, amplitude: float = 0.02) -> np.ndarray:
    """e_k = A ρ^k cos(0.3 k): a mode that decays (ρ < 1) or grows (ρ > 1)."""
    k = np.arange(n)
    return amplitude * rho**k * np.cos(0.3 * k)


def first_trip(error: np.ndarray, envelope: Envelope) -> int | None:
    guard = envelope.guard(100.0)
    for k, e in enumerate(error):
        # A slowly varying error: its velocity is the difference, which the look-ahead uses.
        v = (e - error[k - 1]) * 100.0 if k else 0.0
        if guard.check(np.array([e]), np.array([v]), np.zeros(1)) is not None:
            return k
    return None


def test_a_decaying_oscillation_is_left_alone() -> None:
    assert first_trip(oscillation(0.995), Envelope()) is None


def test_a_growing_oscillation_is_stopped_inside_the_band() -> None:
    error = oscillation(1.01)
    k = first_trip(error, Envelope())
    assert k is not None
    assert np.abs(error[: k + 1]).max() < DEFAULT_BAND_RAD  # caught by growth, not the band
    assert np.abs(error).max() > DEFAULT_BAND_RAD  # left alone it would have left it


def test_too_fast_is_stopped_at_the_stated_fraction_of_the_velocity_limit() -> None:
    guard = Envelope(limits=(LIMIT,)).guard(100.0)
    assert guard.check(np.zeros(1), np.array([3.0]), np.zeros(1)) is None
    reason = guard.check(np.zeros(1), np.array([3.2]), np.zeros(1))
    assert (reason is not None and "velocity" in reason) or "rad/s" in str(reason)


def test_bad_envelopes_are_refused() -> None:
    with pytest.raises(ValueError, match="band"):
        Envelope(band_rad=0.0)
    with pytest.raises(ValueError, match="fraction"):
        Envelope(velocity_fraction=1.5)


def command(u: float) -> RobotInput:
    return RobotInput(tuple(JointInput.effort_command(u) for _ in range(7)))


def test_the_fifo_sends_each_command_d_ticks_late_and_holds_while_it_fills() -> None:
    fifo = CommandFifo(3)
    sent = [fifo(command(float(k))).joints[0].effort for k in range(1, 7)]
    assert sent == [0.0, 0.0, 0.0, 1.0, 2.0, 3.0]
    fifo.ticks = 5  # raised mid-run: the last command is held while the queue grows
    sent = [fifo(command(float(k))).joints[0].effort for k in range(7, 10)]
    assert sent == [3.0, 3.0, 4.0]
    assert CommandFifo(0)(command(7.0)).joints[0].effort == 7.0
    assert zero_effort().joints[0].effort == 0.0


UNSTABLE = (
    (20.0, 80.0),  # K × 20 through the lesson's 80 ms: a fast divergence (band left at tick 19)
    (1.0, 100.0),  # the Bryson gain past its 60 ms ceiling: a slowly growing oscillation
)
"""(gain factor, host delay ms). K × 20 alone does not diverge on this plant: the firmware
clips effort at 27 rad/s², and the clipped loop chatters in velocity while its error decays."""


async def step(
    daemon: Any, factor: float, delay_ms: float, envelope: bool
) -> tuple[np.ndarray, str | None, float]:
    """One step response on a fresh session: (error about the reference, the envelope's
    reason to stop, the error after the stop's position hold)."""
    K = factor * bryson_design(0.05, 1.0, 8.0, 100.0).K.ravel()
    lab_host, lab_port = daemon.lab_address
    session = await Session.open(
        daemon.arms[0].ip, lab_host, lab_port, "virtual", delay_at="host", envelope=envelope
    )
    try:
        trace = await session.step_response(K, 0.05, 300, uplink_delay_ms=delay_ms)
        held = (await session.measured())[0] - 0.05
    finally:
        await session.close()
    return trace.arrays()["q"][:, 0] - 0.05, trace.stopped, float(held)


@pytest.mark.parametrize(("factor", "delay_ms"), UNSTABLE)
async def test_an_unstable_gain_is_stopped_before_the_band_is_left(
    emulator: Callable[..., Any], factor: float, delay_ms: float
) -> None:
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        free, _, _ = await step(daemon, factor, delay_ms, envelope=False)
        guarded, stopped, held = await step(daemon, factor, delay_ms, envelope=True)
    assert np.abs(free).max() > DEFAULT_BAND_RAD  # unguarded, it leaves the band
    assert stopped is not None
    assert np.abs(guarded).max() < DEFAULT_BAND_RAD  # guarded, it never did
    assert abs(held) < DEFAULT_BAND_RAD  # and the position hold braked it inside
    # The guarded run is the unguarded one, cut short (the same loop until the stop).
    np.testing.assert_allclose(guarded, free[: len(guarded)], rtol=0, atol=1e-6)


class Boom(RuntimeError):
    pass


async def test_an_exception_mid_run_ends_in_a_hold_then_idle(
    emulator: Callable[..., Any],
) -> None:
    """Any exception ends as a stop does: the session's close holds the arm, then idles it."""
    K = bryson_design(0.05, 1.0, 8.0, 100.0).K.ravel()
    async with emulator("--plant", "double-integrator", "--clock", "virtual") as daemon:
        lab_host, lab_port = daemon.lab_address
        session = await Session.open(daemon.arms[0].ip, lab_host, lab_port, "virtual")
        lab = await LabClient(lab_host, lab_port).connect()  # the test's own view
        calls = 0
        original = session.driver.send

        def send(command: RobotInput) -> None:
            nonlocal calls
            calls += 1
            if calls == 50:  # mid-step, the joint moving
                raise Boom("a bug in the controller")
            original(command)

        session.driver.send = send  # type: ignore[method-assign]
        try:
            with pytest.raises(Boom):
                await session.step_response(K, 0.05, 300)
            moving = (await lab.status(arm=0))["arms"][0]
            assert moving["modes"][0] == "effort"
        finally:
            session.driver.send = original  # type: ignore[method-assign]
            await session.close()
        arm = (await lab.status(arm=0))["arms"][0]
        await lab.close()
    assert set(arm["modes"]) == {"idle"}
    assert abs(arm["velocities"][0]) < 0.05  # braked by the hold before the idle
