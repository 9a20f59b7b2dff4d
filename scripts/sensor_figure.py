"""Make the README's sensor picture: one view of render_configs/sensor.yaml as colour image, ground-truth
depth, and what the structured-light and the stereo sensor measured (black: no return).

    .venv/bin/python scripts/sensor_figure.py docs/sensor_depth.png [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from generator import pipeline  # noqa: E402
from generator.blender import backend  # noqa: E402
from generator.config import load_config  # noqa: E402
from generator.library import resolve  # noqa: E402
from generator.io.images import read_depth_exr, read_rgb_png  # noqa: E402

PANEL = (256, 192)  # each panel, pixels


def view(model: str, seed: int, out: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb, ground-truth depth, sensor depth) of scene 0, view 0."""
    config = load_config(REPO / "render_configs/sensor.yaml",
                         ["dataset.scenes=1", "dataset.views_per_scene=1", f"dataset.seed={seed}",
                          f"sensor.depth.model={model}"])
    pipeline.generate(config, resolve(config), out, backend=backend)
    image = json.loads((out / "annotations.json").read_text())["images"][0]
    return (read_rgb_png(out / image["file_name"]), read_depth_exr(out / image["depth_file"]),
            read_depth_exr(out / image["sensor_depth_file"]))


def coloured(depth: np.ndarray, near: float, far: float) -> np.ndarray:
    """BGR turbo map of depth in [near, far], near red; no return black."""
    scaled = np.clip((depth - near) / (far - near), 0.0, 1.0)
    image = cv2.applyColorMap((255 * (1.0 - scaled)).astype(np.uint8), cv2.COLORMAP_TURBO)
    image[depth <= 0] = 0
    return image


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="binsynth-figure-") as scratch:
        rgb, truth, structured = view("structured_light", args.seed, Path(scratch) / "structured_light")
        _, _, stereo = view("stereo", args.seed, Path(scratch) / "stereo")
    near, far = np.percentile(truth[truth > 0], [1, 99])
    panels = [rgb[..., ::-1], *(coloured(d, near, far) for d in (truth, structured, stereo))]
    strip = np.hstack([cv2.resize(p, PANEL, interpolation=cv2.INTER_AREA) for p in panels])
    cv2.imwrite(str(args.out), strip, [cv2.IMWRITE_PNG_COMPRESSION, 9])


if __name__ == "__main__":
    main()
