"""`arm delay` over UDP in virtual time: each controller's critical delay, measured by raising
the emulator's uplink delay while the arm tracks the quintic, beside the delayed closed loop."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractAsyncContextManager

import pytest

from client.experiments.arm import ArmSettings, Context, format_table, run_delay
from client.experiments.session import Session

WxaiLab = Callable[[], AbstractAsyncContextManager[Session]]
"""The conftest fixture: `async with wxai_lab() as lab`."""


@pytest.mark.slow
async def test_critical_delays(wxai_lab: WxaiLab) -> None:
    settings = ArmSettings(
        move_s=1.5,
        track_lead_s=0.3,
        track_tail_s=0.7,
        max_delay_ms=40.0,
        delay_controllers=("lqr", "pd", "vendor"),
    )
    async with wxai_lab() as lab:
        result = await run_delay(Context(lab, settings))
    failed = [c for c in result["checks"] if not c["passed"]]
    assert not failed, failed  # the experiment's own checks, as `python -m client arm` exits on
    print(format_table(result))
    rows = {row["controller"]: row for row in result["rows"]}
    lqr, pd, vendor = rows["lqr"], rows["pd"], rows["vendor"]
    # The delayed closed loop on the hover model: the wrist-pitch/elbow mode goes unstable
    # at 2 ticks for the LQR and at 1 tick for the PD loops (their M_jj misjudges it).
    assert lqr["critical_delay_ms_analytic"] == 20.0
    assert pd["critical_delay_ms_analytic"] == 10.0
    # Over the socket the plant is a little more forgiving (its dry friction and damping eat
    # the first tick's slow growth), never less: measured = analytic or one step more.
    for row in (lqr, pd):
        assert row["critical_delay_ms"] in (
            row["critical_delay_ms_analytic"],
            row["critical_delay_ms_analytic"] + settings.delay_step_ms,
        )
        assert row["tried"][-1]["diverged"]
    assert lqr["critical_delay_ms"] > pd["critical_delay_ms"]
    # The vendor's loop is closed in the drives: a delayed reference only lags.
    assert vendor["critical_delay_ms"] is None
    assert len(vendor["tried"]) == 4 and not any(t["diverged"] for t in vendor["tried"])
    assert vendor["tried"][-1]["peak_rad"] > vendor["tried"][0]["peak_rad"]
