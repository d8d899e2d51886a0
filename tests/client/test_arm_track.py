"""`arm track` over UDP in virtual time: the quintic, five ways."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractAsyncContextManager

from client.experiments.arm import ArmSettings, Context, format_table, run_track
from client.experiments.session import Session

WxaiLab = Callable[[], AbstractAsyncContextManager[Session]]
"""The conftest fixture: `async with wxai_lab() as lab`."""


async def test_tvlqr_tracks_better_than_the_hover_lqr(wxai_lab: WxaiLab) -> None:
    settings = ArmSettings(move_s=1.5, track_lead_s=0.3, track_tail_s=0.7)
    async with wxai_lab() as lab:
        result = await run_track(Context(lab, settings))
    failed = [c for c in result["checks"] if not c["passed"]]
    assert not failed, failed  # the experiment's own checks, as `python -m client arm` exits on
    print(format_table(result))
    rows = {row["controller"]: row for row in result["rows"]}
    assert list(rows) == ["lqr", "lqr+ff", "tvlqr", "pd+ff", "vendor"]
    # A feasible reference: the feed-forward alone needs well under the effort limits.
    assert result["trajectory"]["feedforward_demand_max"] < 0.5
    for row in rows.values():
        assert not row["limit_hit"], (row["controller"], row["limits"])
    tvlqr, hover, constant_ff = rows["tvlqr"], rows["lqr"], rows["lqr+ff"]
    # Linearised along the trajectory (feed-forward + scheduled gains) it tracks far better
    # than the constant gain linearised about the hover ...
    assert tvlqr["rms_all_rad"] < 0.5 * hover["rms_all_rad"]
    assert max(tvlqr["peak_rad"]) < max(hover["peak_rad"])
    # ... and nearly all of that is the feed-forward: the schedule's gains change little here.
    assert abs(tvlqr["rms_all_rad"] - constant_ff["rms_all_rad"]) < 0.1 * constant_ff["rms_all_rad"]
    # The vendor's position mode, fed the same reference, is reported beside them (and at
    # these speeds it is the best of them: its loop is closed at 1 kHz in the drives).
    vendor = rows["vendor"]
    assert vendor["rms_all_rad"] < tvlqr["rms_all_rad"]
    assert result["tvlqr"]["ticks"] == 150
