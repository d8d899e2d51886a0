"""`python -m bench.profile`: where the daemon's time goes, sampled by py-spy.

Not a benchmark of the table (py-spy is not a dependency: `pip install py-spy`); it runs two
loads against a fresh daemon and samples it from outside:

* `tick`: N wxai arms (default 4), each driven at 100 Hz (poll + command, as in `scale`): the
  firmware loop dominates;
* `udp`: one wxai arm and a ping-pong client as fast as it goes (as in `rtt`): the datagram path.

For each: the functions with the most samples, inclusive ("total": the function or anything
it called was running), exclusive ("self") and exclusive by source line, as percentages of
the samples in which the daemon was running (py-spy leaves most idle samples out; those it
catches in epoll_wait are left out here), and the daemon's CPU use meanwhile. Written to
`bench/results/profile-<date>T<hhmm>.txt` (a second run the same day keeps the first) and
printed.
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import os
import re
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

from hostio.ports import free_loopbacks

from .procs import connect_holding, daemon
from .scale import CLIENT_HZ, drive_for

RESULTS = Path(__file__).resolve().parent / "results"
IDLE_LEAF = "EpollSelector.select "
FRAME = re.compile(r"^(?P<func>.*?) \((?P<file>[^()]*?)(?::(?P<line>\d+))?\)$")


def py_spy() -> str:
    exe = Path(sys.executable).with_name("py-spy")
    if exe.exists():
        return str(exe)
    found = shutil.which("py-spy")
    if found is None:
        raise SystemExit("bench.profile: py-spy not found (pip install py-spy)")
    return found


def _short(frame: str, keep_line: bool = False) -> str:
    """`func (path/to/file.py:123)` → `func (file.py)` relative to the project or stdlib
    (with `:123` if `keep_line`)."""
    m = FRAME.match(frame)
    if m is None:
        return frame
    path = m["file"]
    for marker in ("/site-packages/", "/lib/python3"):
        if marker in path:
            path = path.split(marker, 1)[1]
            break
    if keep_line and m["line"]:
        path += f":{m['line']}"
    return f"{m['func']} ({path})"


def summarize(raw: str, top: int) -> dict[str, Any]:
    total: Counter[str] = Counter()
    own: Counter[str] = Counter()
    own_lines: Counter[str] = Counter()
    samples = waiting = 0
    for line in raw.splitlines():
        stack, _, count_s = line.rpartition(" ")
        if not stack or not count_s.isdigit():
            continue
        count = int(count_s)
        frames = [_short(f) for f in stack.split(";")]
        if frames[-1].startswith(IDLE_LEAF):
            waiting += count  # in epoll_wait: py-spy does not always see it as idle
            continue
        samples += count
        for f in set(frames):
            total[f] += count
        own[frames[-1]] += count
        own_lines[_short(stack.split(";")[-1], keep_line=True)] += count
    pct = 100.0 / samples if samples else 0.0
    return {
        "samples": samples,
        "waiting": waiting,
        "total": [(f, c * pct) for f, c in total.most_common(top * 3)],
        "self": [(f, c * pct) for f, c in own.most_common(top)],
        "lines": [(f, c * pct) for f, c in own_lines.most_common(top)],
    }


def _interesting(name: str) -> bool:
    """Hide the interpreter's and asyncio's own frames from the inclusive list."""
    return not any(
        s in name
        for s in ("runpy", "<module>", "asyncio/", "emulator/__main__", "(<frozen", "main (")
    )


async def _load(kind: str, ips: list[str], seconds: float) -> None:
    if kind == "tick":
        await drive_for(ips, seconds)
        return
    from .rtt import _block

    driver, hold = await connect_holding(ips[0])
    try:
        await _block(driver, hold, seconds)
    finally:
        await driver.close()


async def profile(kind: str, arms: int, seconds: float, rate: int, top: int) -> str:
    ips = free_loopbacks(arms if kind == "tick" else 1)
    out = Path(tempfile.mkdtemp(prefix="pyspy-")) / "raw.txt"
    async with daemon(ips, "wxai") as d:
        await asyncio.sleep(0.5)
        spy = await asyncio.create_subprocess_exec(
            *(py_spy(), "record", "--pid", str(d.pid), "--rate", str(rate)),
            *("--duration", str(round(seconds)), "--format", "raw", "-o", str(out)),
            stdout=asyncio.subprocess.DEVNULL,
            stderr=asyncio.subprocess.PIPE,
        )
        cpu0, t0 = _cpu(d.pid), time.monotonic()
        await _load(kind, ips, seconds + 1.0)
        busy = (_cpu(d.pid) - cpu0) / (time.monotonic() - t0)
        try:
            _, err = await asyncio.wait_for(spy.communicate(), 30.0)
        except asyncio.TimeoutError:
            spy.kill()  # our own child, by its pid
            await spy.wait()
            raise
    raw = out.read_text() if out.exists() else ""
    shutil.rmtree(out.parent, ignore_errors=True)
    if not raw:
        return f"[{kind}] py-spy wrote nothing: {err.decode(errors='replace')[-400:]}"
    s = summarize(raw, top)
    what = f"{arms} wxai arms at {CLIENT_HZ:g} Hz" if kind == "tick" else "ping-pong, 1 wxai arm"
    lines = [
        f"[{kind}] {what}: {s['samples']} samples running Python (and {s['waiting']} in "
        f"epoll_wait, left out) at {rate} Hz over {seconds:g} s; daemon CPU {busy:.2f} cores",
        "  total %  (inclusive)",
    ]
    shown = [(f, p) for f, p in s["total"] if _interesting(f)][:top]
    lines += [f"  {p:6.1f}  {f}" for f, p in shown]
    lines.append("  self %   (exclusive)")
    lines += [f"  {p:6.1f}  {f}" for f, p in s["self"]]
    lines.append("  self %   by line")
    lines += [f"  {p:6.1f}  {f}" for f, p in s["lines"]]
    return "\n".join(lines)


def _cpu(pid: int) -> float:
    from .procs import cpu_seconds

    return cpu_seconds(pid)


def main() -> None:
    p = argparse.ArgumentParser(prog="python -m bench.profile", description=__doc__)
    p.add_argument("--kind", choices=("tick", "udp"), action="append")
    p.add_argument("--arms", type=int, default=4)
    p.add_argument("--seconds", type=float, default=15.0)
    p.add_argument("--rate", type=int, default=500, help="py-spy samples per second")
    p.add_argument("--top", type=int, default=25)
    p.add_argument("--out", type=Path)
    args = p.parse_args()
    seconds = min(max(args.seconds, 1.0), 120.0)
    kinds = args.kind or ["tick", "udp"]
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    started = dt.datetime.now().astimezone()
    head = f"py-spy profile of the daemon, {started:%Y-%m-%d %H:%M}"
    sections = [f"{head}; load average {load}"]
    for kind in kinds:
        sections.append(asyncio.run(profile(kind, args.arms, seconds, args.rate, args.top)))
    text = "\n\n".join(sections) + "\n"
    print(text)
    out = args.out or RESULTS / f"profile-{started:%Y-%m-%dT%H%M}.txt"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
