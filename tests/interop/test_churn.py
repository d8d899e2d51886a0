"""Configure/cleanup churn of the vendor driver: the daemon's memory and descriptors stay flat.

The bounded version of the soak's `churn` phase (soak/churn.py): a thousand sessions
(about 100 a second on a shared 2-CPU host) against one default daemon, after a warm-up. The
fitted slopes are printed. File descriptors must not grow: a socket kept per session would
add 1000 per 1000 cycles (each sample is the fewest fds over 50 ms, so the last session's
socket, closed when the daemon next runs, is not counted). Resident memory over a few
hundred sessions is dominated by allocator noise, so the bound here only catches a gross
leak (3 KiB or more per session); flatness after the first 1 000 is the soak's to show.
"""

from __future__ import annotations

import sys

import pytest
from interop_harness import Emulator

pytest.importorskip(
    "trossen_arm", reason="vendor driver trossen_arm not importable (no wheel for this platform)"
)
if not sys.platform.startswith("linux"):
    pytest.skip("reads /proc", allow_module_level=True)

from soak.churn import churn

pytestmark = pytest.mark.interop

CYCLES, WARMUP = 1000, 300
RSS_SLOPE_KIB = 3072.0
"""Per 1000 cycles, after the warm-up."""
FD_SLOPE = 2.0


def test_configure_cleanup_churn_leaves_the_daemon_flat(emulator: Emulator) -> None:
    result = churn(emulator.ip, emulator.process.pid, CYCLES, WARMUP, max_seconds=20.0)
    print("churn:", result.summary())
    assert result.failed == 0, result.failures
    assert result.cycles >= 250, f"only {result.cycles} cycles in 20 s"
    lo, hi = result.fd_range
    assert hi - lo <= 1, f"open fds ranged {lo}–{hi} after the warm-up"
    assert abs(result.fd_slope_per_1000) <= FD_SLOPE
    assert result.rss_slope_kib_per_1000 <= RSS_SLOPE_KIB, result.summary()
