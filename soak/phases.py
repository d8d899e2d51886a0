"""The soak's phases: each runs one kind of attack and returns its rows of the table.

`RUNNERS` maps a phase's name (`--only` / `--skip`) to its function; each takes the parsed
command line and the JSON record it adds its details to. `python -m soak` (soak/__main__.py)
picks the phases, prints the table and writes the JSON.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .daemon import REPO, launch, load, shutdown

if TYPE_CHECKING:
    from .churn import ChurnResult

PHASES = ("fuzz", "engine", "blackbox", "flood", "bounds", "faults", "churn", "settings")
Row = dict[str, Any]


def row(attack: str, **cells: Any) -> Row:
    return {"attack": attack, **cells}


# --- phases -----------------------------------------------------------------------------------


def phase_fuzz(args: argparse.Namespace, out: dict[str, Any]) -> list[Row]:
    from fuzz.runner import atheris_available, run_many
    from fuzz.targets import TARGETS

    missing = atheris_available()
    if missing is not None:
        out["fuzz"] = {"skipped": missing}
        return [row("atheris (all decoders)", notes=f"skipped: {missing}")]
    work = Path(tempfile.mkdtemp(prefix="soak-fuzz-"))
    started = load()
    results = run_many(
        list(TARGETS), args.fuzz_inputs, work, parallel=args.parallel, max_seconds=args.fuzz_seconds
    )
    out["fuzz"] = {"workdir": str(work), "load": f"{started} → {load()}"}
    rows = []
    for target, r in results.items():
        out["fuzz"][target] = r.as_dict()
        family = f", min/kind {min(r.selectors.values())}" if len(r.selectors) > 1 else ""
        rows.append(
            row(
                f"atheris {target}",
                inputs=r.inputs,
                crashes=len(r.crashes),
                hangs=len(r.hangs) + (r.error is not None),
                notes=f"cov {r.coverage}, corpus {r.corpus}, {r.seconds:.0f} s"
                f", {r.inputs / max(r.seconds, 1e-9):.0f}/s{family}"
                + (f"; ERROR {r.error[:60]}" if r.error else ""),
            )
        )
    return rows


def phase_engine(args: argparse.Namespace, out: dict[str, Any]) -> list[Row]:
    from fuzz import engine
    from fuzz.seeds import read_corpus
    from fuzz.targets import TARGETS

    rows = []
    out["engine"] = {}
    for target in TARGETS:
        r = engine.run(target, read_corpus(target), args.engine_inputs, seed=20261212)
        out["engine"][target] = r.as_dict()
        rows.append(
            row(
                f"mutation engine {target}",
                inputs=r.inputs,
                crashes=r.crashes,
                hangs=r.hangs,
                notes=f"{r.seconds:.0f} s, slowest input {r.slowest_s * 1e3:.0f} ms",
            )
        )
    return rows


def phase_blackbox(args: argparse.Namespace, out: dict[str, Any]) -> list[Row]:
    from .blackbox import run_blackbox

    rows = []
    out["blackbox"] = {}
    for plant in ("double-integrator", "wxai"):
        os.environ["PYTHONFAULTHANDLER"] = "1"  # a hung daemon dumps its stack on SIGABRT
        emu = launch("--plant", plant)
        started = load()
        try:
            r = run_blackbox(
                emu,
                plant,
                datagrams=args.datagrams,
                frames=args.frames,
                lab=args.lab_messages,
                batches=args.batches,
                max_seconds=args.blackbox_seconds,
            )
            alive = emu.alive
        finally:
            errors = _tracebacks(emu.log_text())
            stack = _stop_or_dump(emu)
        d = r.as_dict()
        d["load"] = f"{started} → {load()}"
        d["hung_daemon_stack"] = stack
        d["handler_exceptions"] = len(errors)
        d["daemon_tracebacks"] = errors[:3]
        out["blackbox"][plant] = d
        c = d["finding_counts"]
        rows.append(
            row(
                f"black box {plant}",
                inputs=r.inputs,
                crashes=r.crashes + (not alive and not r.crashes) + len(errors),
                hangs=r.hangs,
                wrong_source=c["answered_stranger"],
                notes=f"handler exceptions {len(errors)} (daemon alive {alive}); "
                f"{r.udp_endpoint} endpoint + {r.udp_foreign} stranger datagrams, "
                f"{r.tcp_frames} frames, {r.lab_messages} lab; {r.batches} batches"
                f"; dropped {c['dropped']}, stalls {c['stall']}, legit probes failed "
                f"{c['legit_failed']}"
                f"; {r.seconds:.0f} s",
            )
        )
    return rows


def _tracebacks(log: str) -> list[str]:
    """Exceptions the daemon logged (asyncio's 'Exception in callback', the lab's 'lab_bug'):
    a handler that crashed while the daemon lived on."""
    return [
        line[-3000:]
        for line in log.splitlines()
        if "Exception in callback" in line
        or "exception was never retrieved" in line
        or '"lab_bug"' in line
        or "Unhandled exception in client_connected_cb" in line
    ]


def _stop_or_dump(emu: Any) -> str | None:
    """Stop a daemon; if it ignores SIGINT (a hang), SIGABRT it for faulthandler's stack."""
    import signal

    if not emu.alive:
        return None
    try:
        shutdown(emu)
        return None
    except AssertionError:
        pass
    if emu.alive:
        os.kill(emu.process.pid, signal.SIGABRT)
        time.sleep(1.0)
    from .daemon import kill

    kill(emu)
    lines = emu.log_text().splitlines()
    start = next((i for i, line in enumerate(lines) if "Fatal Python error" in line), None)
    return "\n".join(lines[start : start + 20]) if start is not None else None


def phase_flood(args: argparse.Namespace, out: dict[str, Any]) -> list[Row]:
    from .flood import HOST_TICK_S, LegitClient, attack, second_client

    emu = launch("--plant", "double-integrator")
    seconds, rate = str(args.flood_seconds), str(args.flood_rate)
    runs = max(1, math.floor(args.flood_seconds / 1.8))

    async def scenario() -> dict[str, Any]:
        async with LegitClient(emu) as client:
            await client.step()  # warm-up
            res: dict[str, Any] = {"undisturbed": await attack(client, "undisturbed", 5)}
            endpoint = (await client.arm_status())["arms"][0]["endpoint"]
            flood = ["--ip", emu.ip, "--rate", rate, "--seconds", seconds]
            res["garbage"] = await attack(client, "garbage", runs, [*flood, "--kind", "garbage"])
            res["wellformed"] = await attack(
                client, "well-formed", runs, [*flood, "--kind", "wellformed"]
            )
            spoof = ["--bind-ip", "127.0.0.254", "--bind-port", str(endpoint[1])]
            res["spoofed"] = await attack(
                client, "spoofed well-formed", runs, [*flood, "--kind", "wellformed", *spoof]
            )
            burst = ["--ip", emu.ip, "--seconds", str(args.burst_seconds), "--kind", "burst"]
            res["burst"] = await attack(client, "unpaced burst", 1, burst)
            res["undisturbed_after"] = await attack(client, "undisturbed (after)", 3)
            res["second"] = await second_client(client)
            return res

    try:
        res = asyncio.run(scenario())
    finally:
        shutdown(emu)
    base = res["undisturbed"]
    base_settles = [r.settle_s for r in base.runs]
    base_median = statistics.median(base_settles)
    out["flood"] = {k: (v.as_dict() if hasattr(v, "as_dict") else v) for k, v in res.items()}
    rows = []
    for key in ("undisturbed", "garbage", "wellformed", "spoofed", "burst", "undisturbed_after"):
        r = res[key]
        settle = r.settle_s
        delta = None if settle is None else settle - base_median
        lost = r.legit_sent - r.endpoint_datagrams
        sent = r.flood["sent"] if r.flood else 0
        verdict = (
            "within 1 tick"
            if delta is not None and abs(delta) <= HOST_TICK_S + 1e-9
            else "NOT within 1 tick"
        )
        rows.append(
            row(
                f"flood: {r.name}",
                inputs=sent or None,
                crashes=0,
                hangs=0,
                wrong_source=r.wrong_source_accepted,
                missed=f"{r.missed_ticks}/{r.ticks}",
                settle=settle,
                delta=delta,
                notes=(f"{(r.flood or {}).get('rate', 0):.0f}/s, " if r.flood else "")
                + f"runs {[round(x.settle_s, 2) for x in r.runs]}"
                + (
                    f", {verdict}"
                    if key != "undisturbed"
                    else f", spread {max(base_settles) - min(base_settles):.2f} s"
                )
                + f"; stale ticks {r.stale_pct:.0f}%"
                + f"; stranger counted {r.foreign_counted}, client lost {lost}/{r.legit_sent}"
                + f", joints 1-6 moved {r.others_moved:g}; load {r.load}",
            )
        )
    second = res["second"]
    rows.append(
        row(
            "second TCP client",
            inputs=1,
            crashes=0,
            hangs=0,
            wrong_source=0 if second["endpoint_kept"] else 1,
            settle=second["first_client_settle_s"],
            notes=f"{second['outcome'][:70]}; tcp_refused +{second['tcp_refused']}",
        )
    )
    return rows


def phase_bounds(args: argparse.Namespace, out: dict[str, Any]) -> list[Row]:
    from . import bounds

    a = launch("--plant", "double-integrator")
    b = launch("--plant", "double-integrator")
    res: dict[str, Any] = {}
    try:
        trickle = threading.Thread(
            target=lambda: res.__setitem__(
                "trickle", bounds.trickled_frame(b, args.trickle_every_s, args.trickle_hold_s)
            )
        )
        trickle.start()
        res["stall"] = bounds.stalled_frame(a)
        res["oversized"] = bounds.oversized(a)
        res["lab"] = bounds.lab_oversized(a)
        trickle.join()
    finally:
        shutdown(a)
        shutdown(b)
    out["bounds"] = res
    s, t, o, lab = res["stall"], res["trickle"], res["oversized"], res["lab"]
    return [
        row(
            "slow-loris: stalled frame",
            inputs=1,
            crashes=0,
            hangs=0,
            notes=f"closed after {s['closed_after_s']:.1f} s; a driver meanwhile: "
            f"{s['legit_driver_during'][:40]}; after: {s['legit_driver_after']}",
        ),
        row(
            "slow-loris: trickled frame",
            inputs=t["bytes_trickled"],
            crashes=0,
            hangs=int(not t["closed"]),
            notes=f"{'closed' if t['closed'] else 'STILL OPEN'} after {t['held_s']:.0f} s "
            f"(1 byte/{args.trickle_every_s:g} s); the slot is "
            f"{'free again' if t['closed'] else 'still taken'}",
        ),
        row(
            "oversized TCP frames",
            inputs=3,
            crashes=0,
            hangs=0,
            notes=f"4097 closed {o['prefix_4097_closed']}, 65535 closed "
            f"{o['prefix_65535_closed']}, 4096 answered {o['largest_frame_reply']}",
        ),
        row(
            "lab message > 1 MiB",
            inputs=2,
            crashes=0,
            hangs=0,
            notes=f"refused ({'larger than' in lab['reply']}) and closed ({lab['closed']}); "
            f"900 kB answered {lab['legal_900k_answered']}",
        ),
    ]


def phase_faults(args: argparse.Namespace, out: dict[str, Any]) -> list[Row]:
    from . import faults

    res: dict[str, Any] = {"client_killed": []}
    rows = []
    for driver, watchdog in (
        ("armdriver", "hold"),
        ("armdriver", "idle"),
        ("armdriver", "error"),
        ("vendor", "hold"),
    ):
        try:
            k = faults.client_killed(driver, watchdog, watchdog_ms=400.0, freeze_s=0.9)
        except Exception as exc:
            k = {"driver": driver, "watchdog": watchdog, "error": f"{type(exc).__name__}: {exc}"}
        res["client_killed"].append(k)
        if "error" in k:
            rows.append(row(f"client killed ({driver}, {watchdog})", notes=k["error"][:100]))
            continue
        f, d = k["frozen"], k["killed"]
        rows.append(
            row(
                f"client killed ({driver}, {watchdog})",
                crashes=0,
                hangs=0,
                notes=f"frozen: {f['effective_mode']}, {f['error_state']}, moved "
                f"{f['q0_moved_rad']:.3f} rad; killed: {'/'.join(d['modes'])} after "
                f"{d['seconds_to_notice'] * 1e3:.0f} ms, endpoint {d['endpoint']}",
            )
        )
    r = faults.emulator_restart()
    res["restart"] = r
    gap = r["gaps"][0] if r["gaps"] else None
    rows.append(
        row(
            "emulator killed + restarted",
            crashes=0,
            hangs=0,
            notes=(gap["message"][:120] if gap else "NO GAP REPORTED")
            + f"; {r['ticks_before_kill']}/{r['expected_ticks_before_kill']:.0f} ticks kept",
        )
    )
    lab = faults.lab_rules()
    res["lab"] = lab
    rows.append(
        row(
            "lab token / bind rules",
            notes=f"0.0.0.0 w/o token: exit {lab['no_token']['exit_code']}; missing/wrong/right"
            f" token: {[v[0] for v in lab['with_token'].values()]}",
        )
    )
    why = faults.can_mount()
    if why is None:
        d = faults.disk_full_isolated(close_timeout_s=10.0)
        res["disk_full"] = d
        kept = d["recordings_in_target"]
        samples = sorted(set(d["samples_in_target"].values()))
        kept_text = kept if isinstance(kept, str) else f"{len(kept)} whole runs ({samples} ticks)"
        unsaved = sum("not saved" in m for m in d["messages"])
        rows.append(
            row(
                "disk full (280 KiB tmpfs)",
                settle=statistics.median(d["settle_s"]),
                hangs=int(not d["exited"]),
                notes=f"{len(d['settle_s'])} runs kept controlling, {unsaved} said not saved; "
                f"close {d['close'][:8]}; target: {kept_text}; "
                f"process exit {'ok' if d['exited'] else 'BLOCKED'}",
            )
        )
    else:
        rows.append(row("disk full", notes=f"skipped: {why}"))
    out["faults"] = res
    return rows


def phase_churn(args: argparse.Namespace, out: dict[str, Any]) -> list[Row]:
    from .churn import churn

    emu = launch("--plant", "wxai")
    try:
        r = churn(emu.ip, emu.process.pid, args.churn_cycles, args.churn_warmup)
    finally:
        shutdown(emu)
    out["churn"] = r.as_dict()
    return [
        row(
            "configure/cleanup churn (vendor driver)",
            inputs=r.cycles,
            crashes=r.failed,
            hangs=0,
            notes=f"{churn_verdict(r)}: {r.summary()}",
        )
    ]


JUDGED_CYCLES = 10_000
"""Sessions after the warm-up below which VmRSS's slope is not judged. The allocator's heap
keeps growing in steps, more slowly as it goes, long after the first thousand sessions:
the same daemon read +143 to +313 KiB/1 000 over 2 000 sessions, +90 over 8 000 and +48 over
20 000, against the 64 KiB/1 000 a flat run may show. A real per-session leak is far
steeper (the one fixed in the firmware's description writes: 2.2 MiB/1 000), and the
test suite's bounded churn test catches those in 1 000 sessions."""


def churn_verdict(r: ChurnResult) -> str:
    lo, hi = r.fd_range
    if hi - lo > 1:
        return "GROWS (fds)"
    if r.cycles - r.warmup < JUDGED_CYCLES:
        return f"too short to judge VmRSS (fewer than {JUDGED_CYCLES:,} sessions after warm-up)"
    return "flat" if r.rss_slope_kib_per_1000 <= 64.0 else "GROWS"


SETTINGS_TESTS = ("tests/emulator/test_settings.py", "tests/client/test_experiment_settings.py")


def phase_settings(args: argparse.Namespace, out: dict[str, Any]) -> list[Row]:
    """The settings property tests with many more generated command lines and TOML files
    (and daemons started to report their values back) than `make test` runs."""
    env = {
        **os.environ,
        "INERVE_SETTINGS_EXAMPLES": str(args.settings_examples),
        "INERVE_SETTINGS_DAEMONS": str(args.settings_daemons),
    }
    argv = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *SETTINGS_TESTS]
    t0 = time.monotonic()
    proc = subprocess.run(argv, cwd=REPO, env=env, capture_output=True, text=True, check=False)
    tail = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else proc.stderr[-200:]
    out["settings"] = {
        "returncode": proc.returncode,
        "summary": tail,
        "seconds": time.monotonic() - t0,
    }
    return [
        row(
            "settings: generated flags and TOML",
            inputs=args.settings_examples,
            crashes=0 if proc.returncode == 0 else 1,
            hangs=0,
            notes=f"per property; {args.settings_daemons} daemons; {tail}",
        )
    ]


RUNNERS: dict[str, Callable[[argparse.Namespace, dict[str, Any]], list[Row]]] = {
    "fuzz": phase_fuzz,
    "engine": phase_engine,
    "blackbox": phase_blackbox,
    "flood": phase_flood,
    "bounds": phase_bounds,
    "faults": phase_faults,
    "churn": phase_churn,
    "settings": phase_settings,
}
