"""Benchmark: throughput of --workers 1 vs 2 on this machine; prints one JSON line.

Runs the same small dataset (6 scenes x 2 views, 320x240, default render settings) once per
worker count through the CLI, as a user would.

    .venv/bin/python bench/bench_workers.py
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parent.parent
CONFIG = {
    "dataset": {"scenes": 6, "views_per_scene": 2, "seed": 8},
    "camera": {"width": 320, "height": 240},
}


def main() -> None:
    result = {"bench": "workers_throughput", "scenes": 6, "views_per_scene": 2, "resolution": "320x240"}
    with tempfile.TemporaryDirectory() as tmp:
        config = Path(tmp) / "bench.yaml"
        config.write_text(yaml.safe_dump(CONFIG))
        for workers in (1, 2):
            start = time.perf_counter()
            subprocess.run([sys.executable, "-m", "generator", "generate", "--config", str(config), "--out",
                            str(Path(tmp) / f"w{workers}"), "--workers", str(workers), "--quiet"],
                           cwd=REPO, check=True, capture_output=True)
            seconds = time.perf_counter() - start
            result[f"workers_{workers}_s"] = round(seconds, 2)
            result[f"workers_{workers}_scenes_per_min"] = round(6 / seconds * 60, 2)
        same = (Path(tmp) / "w1" / "annotations.json").read_bytes() == (Path(tmp) / "w2" / "annotations.json").read_bytes()
        result["identical_labels"] = same
    print(json.dumps(result, sort_keys=True))


if __name__ == "__main__":
    main()
