"""Run atheris campaigns as subprocesses and read what libFuzzer found.

A campaign is `python -m fuzz.atheris_main TARGET` with a fresh working corpus (seeded from
`fuzz/corpus/TARGET`, which libFuzzer only reads), bounded by `-runs` and `-max_total_time`,
with `-timeout` per input: a `crash-*` artifact is a crash, a `timeout-*` one a hang.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .seeds import CORPUS, REPO
from .targets import MAX_LEN

HANG_S = 5
"""libFuzzer `-timeout`: an input that runs this long is a hang."""


def atheris_available() -> str | None:
    """None if atheris imports here; else why not (e.g. no wheel for this platform)."""
    if importlib.util.find_spec("atheris") is None:
        return "atheris is not installed (pip install atheris; wheels: CPython x86_64 Linux)"
    probe = subprocess.run(
        [sys.executable, "-c", "import atheris"], capture_output=True, text=True, timeout=60
    )
    return None if probe.returncode == 0 else probe.stderr.strip().splitlines()[-1]


@dataclass
class AtherisResult:
    target: str
    inputs: int = 0
    seconds: float = 0.0
    exit_code: int | None = None
    crashes: list[str] = field(default_factory=list)
    hangs: list[str] = field(default_factory=list)
    coverage: int | None = None
    features: int | None = None
    corpus: int | None = None
    selectors: dict[str, int] = field(default_factory=dict)
    error: str | None = None
    """A campaign that failed for another reason (killed, harness error): its last lines."""

    @property
    def ok(self) -> bool:
        return not self.crashes and not self.hangs and self.error is None

    def as_dict(self) -> dict[str, Any]:
        return {
            "target": self.target,
            "engine": "atheris",
            "inputs": self.inputs,
            "seconds": self.seconds,
            "exit_code": self.exit_code,
            "crashes": len(self.crashes),
            "hangs": len(self.hangs),
            "artifacts": self.crashes + self.hangs,
            "coverage_edges": self.coverage,
            "features": self.features,
            "corpus": self.corpus,
            "selectors": self.selectors,
            "error": self.error,
        }


_PROGRESS = re.compile(r"^#(\d+)\s+\w+\s+cov: (\d+) ft: (\d+) corp: (\d+)", re.M)
_DONE = re.compile(r"Done (\d+) runs in")
_EXECUTED = re.compile(r"stat::number_of_executed_units: (\d+)")


def run_atheris(
    target: str,
    runs: int,
    workdir: Path,
    max_seconds: int = 600,
    seed: int = 1,
    hang_s: int = HANG_S,
) -> AtherisResult:
    """One bounded campaign on `target`; the log, corpus and artifacts stay in `workdir`."""
    workdir.mkdir(parents=True, exist_ok=True)
    corpus = workdir / "corpus"
    corpus.mkdir(exist_ok=True)
    stats = workdir / "stats.json"
    log = workdir / "libfuzzer.log"
    command = [
        sys.executable,
        "-m",
        "fuzz.atheris_main",
        target,
        f"-runs={runs}",
        f"-max_total_time={max_seconds}",
        f"-timeout={hang_s}",
        f"-max_len={MAX_LEN[target]}",
        f"-seed={seed}",
        f"-artifact_prefix={workdir}/",
        "-print_final_stats=1",
        "-rss_limit_mb=4096",
        str(corpus),
        str(CORPUS / target),
    ]
    result = AtherisResult(target)
    start = time.monotonic()
    with log.open("wb") as out:
        try:
            proc = subprocess.run(
                command,
                cwd=REPO,
                stdout=out,
                stderr=subprocess.STDOUT,
                env={**os.environ, "FUZZ_STATS": str(stats), "PYTHONHASHSEED": "0"},
                timeout=max_seconds + 120,
            )
            result.exit_code = proc.returncode
        except subprocess.TimeoutExpired:
            result.error = f"campaign did not end within {max_seconds + 120} s (killed)"
    result.seconds = time.monotonic() - start
    text = log.read_text("utf-8", "replace")
    result.crashes = sorted(str(p) for p in workdir.glob("crash-*"))
    result.hangs = sorted(str(p) for p in workdir.glob("timeout-*"))
    executed = [int(x) for x in _EXECUTED.findall(text)] or [int(x) for x in _DONE.findall(text)]
    if stats.exists():
        counted = json.loads(stats.read_text())
        result.selectors = dict(counted.get("selectors", {}))
        executed.append(int(counted["inputs"]))
    result.inputs = max(executed, default=0)
    progress = _PROGRESS.findall(text)
    if progress:
        _, cov, ft, corp = progress[-1]
        result.coverage, result.features, result.corpus = int(cov), int(ft), int(corp)
    if result.error is None and result.exit_code not in (0, None) and result.ok:
        result.error = "\n".join(text.strip().splitlines()[-15:])
    return result


def run_many(
    targets: list[str],
    runs: int,
    workdir: Path,
    parallel: int = 2,
    max_seconds: int = 600,
    seed: int = 1,
) -> dict[str, AtherisResult]:
    """Campaigns on several targets, `parallel` subprocesses at a time."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=max(1, parallel)) as pool:
        futures = {
            t: pool.submit(run_atheris, t, runs, workdir / t, max_seconds, seed) for t in targets
        }
        return {t: f.result() for t, f in futures.items()}
