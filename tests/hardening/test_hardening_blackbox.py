"""Mutated captures against a live daemon: every datagram from the endpoint answered, none to a
stranger, every clean frame answered, every lab connection ended, the daemon alive after each
batch and serving a legitimate client (soak: `python -m soak`, ≥ 100 000 datagrams)."""

from __future__ import annotations

from collections.abc import Callable

from soak.blackbox import run_blackbox
from soak.daemon import Emulator


def test_mutated_captures_never_crash_or_hang_the_daemon(
    launch_emulator: Callable[..., Emulator],
) -> None:
    emu = launch_emulator("--plant", "double-integrator")
    result = run_blackbox(
        emu, "double-integrator", datagrams=3000, frames=600, lab=200, batches=5, probe_every=5
    )
    summary = result.as_dict()
    print({k: v for k, v in summary.items() if k != "findings"})
    assert emu.alive
    assert not result.findings, result.findings[:5]
    assert result.udp_answered == result.udp_endpoint >= 3000
    assert result.foreign_counted >= result.udp_foreign > 0
    assert result.tcp_answered + result.tcp_prefix_corrupted + result.tcp_closed_by_design >= 600
    assert result.legit_probes >= 1
