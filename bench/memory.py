"""Memory: the daemon's resident set with 1 and with 8 wxai arms, beside what it is made of.

Each daemon is fresh, every arm driven at 100 Hz (poll + command) for a warm-up before
VmRSS is read from /proc/<pid>/status (VmHWM, the peak, beside it). Two baselines, measured
the same way in the same run: the interpreter with the daemon's imports and nothing built
(`import emulator.io.daemon`, which brings numpy and mujoco), and `trossen-arm-sim` serving one
client, when installed.
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
from typing import Any

from hostio.ports import free_loopbacks

from . import Options, Row, register
from .procs import child, daemon, memory_kb
from .rtt import SIM_VERSION, _sim_argv
from .scale import drive_for

ARMS = (1, 8)
TARGET_MB = 150.0
IMPORTS = "import emulator.io.daemon, sys; print('ready', flush=True); sys.stdin.read()"


def _row(name: str, kind: str, kb: dict[str, int], **extra: Any) -> Row:
    return {
        "name": name,
        "kind": kind,
        "rss_mb": kb.get("VmRSS", 0) / 1024,
        "hwm_mb": kb.get("VmHWM", 0) / 1024,
        "anon_mb": kb.get("RssAnon", 0) / 1024,
        "file_mb": kb.get("RssFile", 0) / 1024,
        **extra,
    }


async def _measure(opts: Options) -> list[Row]:
    warm_s = 2.0 if opts.quick else 5.0
    ips = free_loopbacks(max(ARMS) + 1)
    rows: list[Row] = []
    for n in ARMS:
        async with daemon(ips[:n], "wxai", stop_timeout_s=3.0) as d:
            try:
                await drive_for(ips[:n], warm_s)
                warm = "complete"
            except (asyncio.TimeoutError, ConnectionError, OSError, RuntimeError) as exc:
                # An overloaded host: the daemon's loop fell behind; its footprint still counts.
                warm = f"incomplete: {type(exc).__name__} {exc}".strip()
            kb = memory_kb(d.pid)
            rows.append(_row(f"daemon, {n} wxai arm(s)", "daemon", kb, arms=n, warm_up=warm))
    argv = [sys.executable, "-c", IMPORTS]
    proc = await asyncio.create_subprocess_exec(
        *argv, stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE
    )
    try:
        assert proc.stdout is not None and proc.stdin is not None
        await asyncio.wait_for(proc.stdout.readline(), 60.0)
        rows.append(_row("interpreter + the daemon's imports", "baseline", memory_kb(proc.pid)))
        proc.stdin.close()
        await asyncio.wait_for(proc.wait(), 10.0)
    finally:
        if proc.returncode is None:
            proc.kill()  # our own child, by its pid
            await proc.wait()
    sim_argv = _sim_argv(ips[-1], 0)
    if sim_argv is not None:
        from .procs import free_port

        sim_argv[-1] = str(free_port(ips[-1]))
        with contextlib.suppress(RuntimeError):
            async with child("trossen-arm-sim", sim_argv, lambda line: "Listening on" in line) as c:
                await drive_for(ips[-1:], warm_s)
                rows.append(
                    _row(f"trossen-arm-sim {SIM_VERSION}, 1 arm", "baseline", memory_kb(c.pid))
                )
    one = next(r for r in rows if r.get("arms") == 1)
    eight = next(r for r in rows if r.get("arms") == max(ARMS))
    one["meets_target"] = bool(one["rss_mb"] <= TARGET_MB)
    rows.append(
        {
            "name": "per extra arm",
            "kind": "derived",
            "mb_per_arm": (eight["rss_mb"] - one["rss_mb"]) / (max(ARMS) - 1),
            "ratio_8_to_1": eight["rss_mb"] / one["rss_mb"] if one["rss_mb"] else None,
        }
    )
    return rows


def render(rows: list[Row], opts: Options, machine: dict[str, Any]) -> str:
    lines = [
        "memory (VmRSS after a warm-up with every arm driven at 100 Hz)",
        f"{'process':<37}{'RSS MB':>8}{'peak MB':>9}{'anon MB':>9}{'file MB':>9}  notes",
    ]
    for row in rows:
        if row["kind"] in ("daemon", "baseline"):
            note = ""
            if "meets_target" in row:
                ok = "met" if row["meets_target"] else "NOT met"
                note = f"target ≤ {TARGET_MB:g} MB {ok}"
            if row.get("warm_up", "complete") != "complete":
                note += f" (warm-up {row['warm_up']})"
            lines.append(
                f"{row['name']:<37}{row['rss_mb']:8.1f}{row['hwm_mb']:9.1f}{row['anon_mb']:9.1f}"
                f"{row['file_mb']:9.1f}  {note}"
            )
        elif row["kind"] == "derived":
            lines.append(
                f"{'each extra wxai arm':<37}{row['mb_per_arm']:8.1f}{'':>27}  "
                f"8 arms / 1 arm = {row['ratio_8_to_1']:.2f}×"
            )
    return "\n".join(lines)


@register("memory", render=render)
def run(opts: Options) -> list[Row]:
    return asyncio.run(_measure(opts))
