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
from pathlib import Path
from typing import Any

from . import MODULES, Options, load

RESULTS = Path(__file__).resolve().parent / "results"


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
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    p.add_argument("--seconds", type=float, default=30.0, help="per phase (default 30)")
    p.add_argument("--quick", action="store_true", help="5 s per phase")
    p.add_argument(
        "--only", action="append", choices=MODULES, help="run only this benchmark (repeatable)"
    )
    p.add_argument("--out", type=Path, help="JSON path (default bench/results/<date>.json)")
    args = p.parse_args(argv)
    if not 0.5 <= args.seconds <= 600:
        p.error("--seconds: between 0.5 and 600")
    opts = Options(seconds=5.0 if args.quick else args.seconds, quick=args.quick)
    info = machine()
    started = dt.datetime.now().astimezone()
    report: dict[str, Any] = {
        "started_at": started.isoformat(timespec="seconds"),
        "machine": info,
        "options": {"seconds": opts.seconds, "quick": opts.quick},
        "benchmarks": {},
    }
    sections: list[str] = []
    for bench in load(args.only):
        t0 = time.monotonic()
        rows = bench.run(opts)
        report["benchmarks"][bench.name] = {"rows": rows, "elapsed_s": time.monotonic() - t0}
        sections.append(bench.render(rows, opts, info))
    info["loadavg_end"] = list(os.getloadavg())
    print("\n\n".join(sections))
    out = args.out or RESULTS / f"{started.date().isoformat()}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
