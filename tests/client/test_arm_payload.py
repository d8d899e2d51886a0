"""`arm payload` over UDP in virtual time: 0.2 → 0.5 kg mid-run."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractAsyncContextManager

import numpy as np
import pytest

from client.experiments.arm import ArmSettings, Context, format_table, run_payload
from client.experiments.session import Session

WxaiLab = Callable[[], AbstractAsyncContextManager[Session]]
"""The conftest fixture: `async with wxai_lab() as lab`."""


@pytest.mark.slow
async def test_recomputing_restores_the_settling_time(wxai_lab: WxaiLab) -> None:
    async with wxai_lab() as lab:
        result = await run_payload(Context(lab, ArmSettings()))
        status = await lab.lab.status(arm=0)
    failed = [c for c in result["checks"] if not c["passed"]]
    assert not failed, failed  # the experiment's own checks, as `python -m client arm` exits on
    print(format_table(result))
    assert result["payload_before_kg"] == 0.2 and result["payload_after_kg"] == 0.5
    rows = {row["controller"]: row for row in result["rows"]}
    assert set(rows) == {"lqr stale", "lqr recomputed", "lqr new τ* only", "vendor"}
    for row in rows.values():
        assert row["limits"]["error_state"] == "none"
        assert row["settle_pre_s"] is not None and row["settle_post_s"] is not None
    fresh, stale = rows["lqr recomputed"], rows["lqr stale"]
    # The recomputed gain (and τ*) settles the same step as fast as before the change.
    assert fresh["settle_post_s"] == pytest.approx(fresh["settle_pre_s"], rel=0.10)
    # The stale one's degradation: it settles, but 0.3 kg of gravity it does not cancel leaves
    # the arm sagging far from the reference.
    steady = {name: np.abs(row["steady_error_post_rad"]).max() for name, row in rows.items()}
    assert steady["lqr stale"] > 0.03
    assert steady["lqr stale"] > 2.5 * steady["lqr recomputed"]
    assert max(stale["sag_rad"]) > 0.05 > max(fresh["sag_rad"])
    # The vendor loop, which knows no payload, is reported beside them.
    assert rows["vendor"]["settle_ratio"] is not None
    # The lab's payload op reached the plant (the status shows no error after the runs).
    assert status["arms"][0]["error_state"] == "none"
