"""`python -m soak`: the long hardening run; prints one table, writes JSON.

Phases (`--only` / `--skip` by name): `fuzz` (atheris, ≥ 1 000 000 inputs per decoder),
`engine` (the seeded mutation engine, as a cross-check), `blackbox` (≥ 100 000 datagrams,
mutated frames and lab messages to live daemons, both plants), `flood` (20 000 datagrams/s
for 10 s of garbage, of well-formed and of spoofed inputs, and an unpaced burst, while the
lesson's host loop regulates; a second TCP client), `bounds` (stalled and trickled frames at
the real 10 s bound, oversized frames, a lab message over 1 MiB) and `faults` (client killed
mid-move, emulator killed and restarted, lab token rules, disk full) and `churn` (100 000
configure/cleanup sessions of the vendor driver; the daemon's VmRSS and fds must stay flat after
the first 1 000). `--quick` runs every
phase with small counts (a smoke test of the soak itself).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

from .daemon import REPO, load
from .phases import PHASES, RUNNERS, Row, row

RESULTS = REPO / "soak" / "results"

# --- the table ----------------------------------------------------------------------------------


def _cell(value: Any, fmt: str = "{}") -> str:
    if value is None:
        return "—"
    if isinstance(value, float) and not math.isfinite(value):
        return "inf"
    return fmt.format(value)


def format_table(rows: list[Row]) -> str:
    head = (
        f"{'attack':<38} {'inputs':>9} {'crash':>5} {'hang':>4} {'wrong src':>9} "
        f"{'missed ticks':>12} {'settle':>7} {'Δ':>6}  notes"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['attack']:<38} {_cell(r.get('inputs'), '{:,}'):>9} {_cell(r.get('crashes')):>5} "
            f"{_cell(r.get('hangs')):>4} {_cell(r.get('wrong_source')):>9} "
            f"{_cell(r.get('missed')):>12} {_cell(r.get('settle'), '{:.2f}s'):>7} "
            f"{_cell(r.get('delta'), '{:+.2f}'):>6}  {r.get('notes', '')}"
        )
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m soak", description=__doc__)
    p.add_argument("--only", nargs="+", choices=PHASES)
    p.add_argument("--skip", nargs="+", choices=PHASES, default=[])
    p.add_argument("--quick", action="store_true", help="small counts: a smoke test of the soak")
    p.add_argument("--fuzz-inputs", type=int, default=1_000_000, help="per decoder")
    p.add_argument("--fuzz-seconds", type=int, default=420, help="cap per campaign")
    p.add_argument("--parallel", type=int, default=2, help="atheris campaigns at a time")
    p.add_argument("--engine-inputs", type=int, default=100_000, help="per decoder")
    p.add_argument("--datagrams", type=int, default=100_000, help="per plant, from the endpoint")
    p.add_argument("--frames", type=int, default=20_000, help="configuration frames per plant")
    p.add_argument("--lab-messages", type=int, default=2_000, help="per plant")
    p.add_argument("--batches", type=int, default=40)
    p.add_argument("--blackbox-seconds", type=float, default=240.0, help="cap per plant")
    p.add_argument("--flood-rate", type=float, default=20_000.0)
    p.add_argument("--flood-seconds", type=float, default=10.0)
    p.add_argument("--burst-seconds", type=float, default=3.0)
    p.add_argument("--trickle-every-s", type=float, default=4.0)
    p.add_argument("--trickle-hold-s", type=float, default=24.0)
    p.add_argument("--churn-cycles", type=int, default=100_000, help="configure/cleanup sessions")
    p.add_argument("--churn-warmup", type=int, default=1_000, help="sessions left out of the fit")
    p.add_argument("--settings-examples", type=int, default=2_000, help="per property")
    p.add_argument("--settings-daemons", type=int, default=20)
    p.add_argument("--json", type=Path, help=f"default: {RESULTS}/soak-<time>.json")
    return p


def quick(args: argparse.Namespace) -> None:
    args.fuzz_inputs, args.fuzz_seconds, args.engine_inputs = 20_000, 60, 5_000
    args.datagrams, args.frames, args.lab_messages, args.batches = 3_000, 600, 200, 5
    args.flood_seconds, args.burst_seconds = 3.0, 1.0
    args.trickle_every_s, args.trickle_hold_s = 2.0, 6.0
    args.settings_examples, args.settings_daemons = 100, 3
    args.churn_cycles, args.churn_warmup = 2_000, 500


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.quick:
        quick(args)
    phases = [p for p in (args.only or PHASES) if p not in args.skip]
    out: dict[str, Any] = {
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "argv": sys.argv[1:] if argv is None else argv,
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "platform": platform.platform(),
        },
        "phases": {},
    }
    rows: list[Row] = []
    t_all = time.monotonic()
    for name in phases:
        t0, started = time.monotonic(), load()
        print(f"soak: {name} (load {started}) …", file=sys.stderr, flush=True)
        try:
            phase_rows = RUNNERS[name](args, out)
        except Exception as exc:  # a phase that breaks is a finding, and the others still run
            phase_rows = [row(f"{name} (phase failed)", notes=f"{type(exc).__name__}: {exc}"[:150])]
            out.setdefault("errors", {})[name] = repr(exc)
        rows.extend(phase_rows)
        out["phases"][name] = {
            "seconds": time.monotonic() - t0,
            "load": f"{started} → {load()}",
        }
    out["seconds"] = time.monotonic() - t_all
    out["rows"] = rows
    table = format_table(rows)
    out["table"] = table
    path = args.json or RESULTS / f"soak-{time.strftime('%Y%m%d-%H%M%S')}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=1, default=str) + "\n")
    print(table)
    shown = path.relative_to(REPO) if path.is_relative_to(REPO) else path
    print(
        f"\n{len(phases)} phases in {out['seconds'] / 60:.1f} min; load now {load()}; JSON: {shown}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
