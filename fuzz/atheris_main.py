"""`python -m fuzz.atheris_main TARGET [libFuzzer flags] [CORPUS_DIR …]`: one atheris campaign.

`protocol` is imported under atheris' bytecode instrumentation, so libFuzzer is guided by the
decoders' own branch coverage (the harness itself is left uninstrumented: it only slows it).
libFuzzer writes new inputs to the first corpus directory and a `crash-*` / `timeout-*` file
for a finding (`-artifact_prefix`). With `FUZZ_STATS=PATH` the harness writes its own count of
inputs and per-selector counts there every 50 000 inputs and at the `-runs` limit (libFuzzer
exits without running Python's atexit handlers).
"""

from __future__ import annotations

import json
import os
import sys
from collections import Counter
from pathlib import Path


def main(argv: list[str]) -> None:
    import atheris

    if len(argv) < 2:
        raise SystemExit("usage: python -m fuzz.atheris_main TARGET [libFuzzer flags] [DIR …]")
    name = argv[1]
    with atheris.instrument_imports(include=["protocol"]):
        from fuzz.targets import TARGETS, selector
    if name not in TARGETS:
        raise SystemExit(f"unknown target {name!r}; known: {', '.join(TARGETS)}")
    target = TARGETS[name]
    stats_path = os.environ.get("FUZZ_STATS")
    runs = next((int(a.split("=", 1)[1]) for a in argv if a.startswith("-runs=")), -1)
    count = 0
    chosen: Counter[str] = Counter()

    def dump() -> None:
        if stats_path:
            tmp = Path(stats_path + ".tmp")
            tmp.write_text(json.dumps({"target": name, "inputs": count, "selectors": chosen}))
            tmp.replace(stats_path)

    def one(data: bytes) -> None:
        nonlocal count
        count += 1
        which = selector(name, data)
        if which is not None:
            chosen[which] += 1
        if count % 50_000 == 0 or count == runs:
            dump()
        target(data)

    atheris.Setup([argv[0], *argv[2:]], one)
    atheris.Fuzz()


if __name__ == "__main__":
    main(sys.argv)
