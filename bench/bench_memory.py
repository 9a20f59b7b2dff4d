"""Benchmark: memory of one long run in one process (200 tiny scenes); prints one JSON line.

Reports resident memory after scene 10 and after the last scene; the target is growth under 50 MB.

    .venv/bin/python bench/bench_memory.py [--scenes 200]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from generator.config import validate  # noqa: E402


def rss_mb() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenes", type=int, default=200)
    args = parser.parse_args()
    from generator import pipeline
    from generator.blender import backend
    from generator.library import resolve

    config = validate({
        "dataset": {"scenes": args.scenes, "views_per_scene": 1, "seed": 5, "min_visible_pixels": 5},
        "camera": {"width": 64, "height": 48},
        "objects": {"count": [6, 10]},
        "render": {"samples": 1, "denoiser": "none"},
    }, "bench")
    samples: dict[int, float] = {}

    def on_view(scene_id: int, view_id: int) -> None:
        samples[scene_id + 1] = rss_mb()

    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        pipeline.generate(config, resolve(config, "bench"), Path(tmp) / "ds", backend=backend, on_view=on_view)
    print(json.dumps({
        "bench": "memory_long_run",
        "scenes": args.scenes,
        "rss_mb_after_scene_10": round(samples[10], 1),
        "rss_mb_after_last_scene": round(samples[args.scenes], 1),
        "growth_mb": round(samples[args.scenes] - samples[10], 1),
        "rss_mb_every_50": {k: round(v, 1) for k, v in samples.items() if k % 50 == 0},
        "seconds": round(time.perf_counter() - start, 1),
    }, sort_keys=True))


if __name__ == "__main__":
    main()
