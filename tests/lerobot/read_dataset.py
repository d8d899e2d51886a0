"""Print a local LeRobot dataset's frames as JSON, per episode: run by the LeRobot
environment's interpreter (it has pandas and pyarrow; the test environment need not).

    .venv-lerobot/bin/python tests/lerobot/read_dataset.py DATASET_ROOT
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pandas as pd


def main() -> None:
    root = Path(sys.argv[1])
    files = sorted((root / "data").rglob("*.parquet"))
    if not files:
        sys.exit(f"read_dataset: no parquet files under {root / 'data'}")
    frames = pd.concat([pd.read_parquet(f) for f in files]).sort_values(
        ["episode_index", "frame_index"]
    )
    out = {
        int(episode): {
            "timestamp": group["timestamp"].astype(float).tolist(),
            "action": [list(map(float, a)) for a in group["action"]],
            "state": [list(map(float, s)) for s in group["observation.state"]],
        }
        for episode, group in frames.groupby("episode_index")
    }
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
