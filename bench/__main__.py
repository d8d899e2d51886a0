"""`python -m bench` (`make bench`): run the benchmarks, print one table, write the JSON.

Every figure is measured in the same run as its baseline, on the machine described in the
JSON, because timing numbers from different runs or machines are not comparable.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import sys
import time
import traceback
from importlib import metadata
from pathlib import Path
from typing import Any

from . import MODULES, Options, load

RESULTS = Path(__file__).resolve().parent / "results"
PACKAGES = ("numpy", "mujoco", "numba", "scipy", "msgpack", "trossen-arm")
"""Whose versions the JSON records: the ones whose speed is in the figures."""


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine() -> dict[str, Any]:
    """Enough to tell whether two result files may be compared (and how busy the host was)."""
    return {
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "cpu_model": cpu_model(),
        "python": platform.python_version(),
        "loadavg_start": list(os.getloadavg()),
        "cpu_pressure_start": cpu_pressure(),
        "python_loop_ns": python_loop_ns(),
        "packages": {name: package_version(name) for name in PACKAGES},
    }


def python_loop_ns() -> float:
    """One iteration of a plain Python loop (an add, best of five million-iteration runs), in
    ns. The VMs these runs share differ by two or more at Python from one day to the next, and
    a tick is mostly Python: this is the yardstick for reading another run's microseconds."""
    best = float("inf")
    for _ in range(5):
        t0, total = time.perf_counter_ns(), 0
        for i in range(1_000_000):
            total += i
        best = min(best, time.perf_counter_ns() - t0)
    return best / 1e6


def package_version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def cpu_pressure() -> dict[str, float] | None:
    """PSI: the share of time some runnable task waited for a CPU (avg10/60/300, %)."""
    try:
        line = Path("/proc/pressure/cpu").read_text().splitlines()[0]
    except (OSError, IndexError):
        return None
    fields = dict(f.split("=", 1) for f in line.split()[1:])
    return {k: float(v) for k, v in fields.items() if k.startswith("avg")}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    p.add_argument("--seconds", type=float, default=30.0, help="per phase (default 30)")
    p.add_argument("--quick", action="store_true", help="5 s per phase")
    p.add_argument(
        "--only", action="append", choices=MODULES, help="run only this benchmark (repeatable)"
    )
    p.add_argument("--out", type=Path, help="JSON path (default bench/results/<date>T<hhmm>.json)")
    p.add_argument(
        "--md",
        type=Path,
        help="also write the table as Markdown here (default: bench/results/latest.md, "
        "for a full run: every benchmark, not --quick)",
    )
    args = p.parse_args(argv)
    if not 0.5 <= args.seconds <= 600:
        p.error("--seconds: between 0.5 and 600")
    opts = Options(seconds=5.0 if args.quick else args.seconds, quick=args.quick)
    info = machine()
    t_start = time.monotonic()
    started = dt.datetime.now().astimezone()
    report: dict[str, Any] = {
        "started_at": started.isoformat(timespec="seconds"),
        "machine": info,
        "options": {"seconds": opts.seconds, "quick": opts.quick},
        "benchmarks": {},
    }
    sections: list[str] = []
    benches = load(args.only)
    for i, bench in enumerate(benches, 1):
        # Progress on stderr (the table goes to stdout at the end): a full run takes minutes.
        print(f"bench: [{i}/{len(benches)}] {bench.name} ...", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        try:
            rows = bench.run(opts)
        except Exception as exc:  # one benchmark's failure must not lose the others' figures
            traceback.print_exc()
            error = f"{type(exc).__name__}: {exc}"
            report["benchmarks"][bench.name] = {
                "error": error,
                "elapsed_s": time.monotonic() - t0,
            }
            sections.append(f"{bench.name}: FAILED ({error.splitlines()[0][:300]})")
            continue
        report["benchmarks"][bench.name] = {"rows": rows, "elapsed_s": time.monotonic() - t0}
        sections.append(bench.render(rows, opts, info))
        print(f"bench: {bench.name} done in {time.monotonic() - t0:.0f} s", file=sys.stderr)
    info["loadavg_end"] = list(os.getloadavg())
    info["cpu_pressure_end"] = cpu_pressure()
    report["elapsed_s"] = time.monotonic() - t_start
    table = "\n\n".join(sections)
    print(table)
    # The start time in the name: a second run on the same day keeps the first one's file.
    out = args.out or RESULTS / f"{started:%Y-%m-%dT%H%M}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"\nwrote {out}")
    md = args.md or (RESULTS / "latest.md" if args.only is None and not args.quick else None)
    if md is not None:
        md.parent.mkdir(parents=True, exist_ok=True)
        md.write_text(markdown(table, report))
        print(f"wrote {md}")
    return 0


def markdown(table: str, report: dict[str, Any]) -> str:
    """The printed table as a README section: the machine line, then the table verbatim."""
    m = report["machine"]
    load0 = " ".join(f"{x:.2f}" for x in m["loadavg_start"])
    load1 = " ".join(f"{x:.2f}" for x in m["loadavg_end"])
    psi = ""
    if m.get("cpu_pressure_start") and m.get("cpu_pressure_end"):
        a, b = m["cpu_pressure_start"], m["cpu_pressure_end"]
        psi = (
            f" CPU pressure (some, avg60) {a['avg60']:.0f} % → {b['avg60']:.0f} % "
            "(the share of time a runnable task waited for a CPU)."
        )
    speed = ""
    if m.get("python_loop_ns"):
        speed = f" A plain Python loop: {m['python_loop_ns']:.1f} ns an iteration."
    versions = ", ".join(f"{k} {v}" for k, v in (m.get("packages") or {}).items() if v)
    opts = report["options"]
    run = "python -m bench" + (" --quick" if opts["quick"] else f" --seconds {opts['seconds']:g}")
    return (
        f"Machine: {m['cpu_model']}, {m['cpu_count']} CPUs, {m['platform']}, Python "
        f"{m['python']}; load average (1, 5, 15 min) {load0} at the start, {load1} at the end."
        f"{psi}{speed} `{run}`, {report['started_at']}, {report['elapsed_s'] / 60:.1f} min."
        f"{' Packages: ' + versions + '.' if versions else ''}\n\n"
        f"```text\n{table}\n```\n"
    )


if __name__ == "__main__":
    sys.exit(main())
