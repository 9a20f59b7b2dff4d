"""Benchmark: clipping of object pixels under each exposure setting; prints one JSON line.

Per case (the demo config, the YCB preset at a smaller size, a bin of white parts), per exposure
setting (a fixed EV 0, i.e. no exposure control as before, and auto exposure) and view transform:
the share of object pixels (instance map > 0) that are pure white (all channels 255) and that have
at least one clipped channel, per view, their mean and worst, and the EV each view got.

    .venv/bin/python bench/bench_exposure.py [--cases demo,ycb,white] [--out bench/results/exposure.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import trimesh  # noqa: E402
import yaml  # noqa: E402

from bench_output import emit  # noqa: E402

from generator.config import apply_overrides, validate  # noqa: E402

SETTINGS = {
    "fixed_ev0_standard": {"exposure": 0.0, "view_transform": "standard"},
    "auto_standard": {"exposure": "auto", "view_transform": "standard"},
    "auto_agx": {"exposure": "auto", "view_transform": "agx"},
}


def white_parts(folder: Path) -> list[str]:
    """Boxes, cylinders and spheres with a white, lightly glossy material (sidecars)."""
    shapes = {"white_box": trimesh.creation.box((0.09, 0.06, 0.04)),
              "white_cylinder": trimesh.creation.cylinder(0.035, 0.1, sections=48),
              "white_sphere": trimesh.creation.icosphere(3, 0.04)}
    for name, mesh in shapes.items():
        mesh.export(folder / f"{name}.stl")
        (folder / f"{name}.yaml").write_text(yaml.safe_dump({"material": {
            "palette": [[0.85, 0.85, 0.85], [0.92, 0.92, 0.9]], "roughness": [0.25, 0.5]}}), encoding="utf-8")
    return list(shapes)


def case_config(case: str, tmp: Path) -> dict:
    if case == "demo":
        return yaml.safe_load((REPO / "render_configs" / "default.yaml").read_text())
    if case == "ycb":
        raw = yaml.safe_load((REPO / "render_configs" / "ycb.yaml").read_text())
        return apply_overrides(raw, ["dataset.scenes=2", "dataset.views_per_scene=3", "camera.width=640",
                                     "camera.height=360"], "ycb")
    folder = tmp / "white_parts"
    folder.mkdir()
    names = white_parts(folder)
    raw = yaml.safe_load((REPO / "render_configs" / "default.yaml").read_text())
    raw["dataset"]["scenes"] = 2
    raw["objects"] = {"count": [14, 18], "classes": {n: 1 for n in names}, "mesh_paths": [str(folder)]}
    return raw


def clipping(dataset: Path) -> dict:
    from generator.io.images import read_instance_png, read_rgb_png

    white, clipped = [], []
    for rgb_path in sorted(dataset.glob("scenes/*/rgb_*.png")):
        rgb = read_rgb_png(rgb_path)
        objects = read_instance_png(rgb_path.with_name(rgb_path.name.replace("rgb_", "instance_"))) > 0
        pixels = rgb[objects]
        white.append(float((pixels == 255).all(axis=1).mean()))
        clipped.append(float((pixels == 255).any(axis=1).mean()))
    coco = json.loads((dataset / "annotations.json").read_text())
    return {"views": len(white),
            "pure_white_mean": round(float(np.mean(white)), 4), "pure_white_worst": round(max(white), 4),
            "clipped_channel_mean": round(float(np.mean(clipped)), 4), "clipped_channel_worst": round(max(clipped), 4),
            "exposure_ev": [image["camera"]["exposure_ev"] for image in coco["images"]]}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--cases", default="demo,ycb,white")
    parser.add_argument("--settings", default=",".join(SETTINGS))
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()

    from generator import pipeline
    from generator.blender import backend
    from generator.library import resolve

    result = {"bench": "exposure"}
    for case in args.cases.split(","):
        for name in args.settings.split(","):
            with tempfile.TemporaryDirectory() as tmp:
                raw = case_config(case, Path(tmp))
                raw.setdefault("camera", {}).update(SETTINGS[name])
                config = validate(raw, case)
                start = time.perf_counter()
                pipeline.generate(config, resolve(config, case), Path(tmp) / "dataset", backend=backend)
                figures = clipping(Path(tmp) / "dataset")
                figures["seconds"] = round(time.perf_counter() - start, 1)
                result[f"{case}/{name}"] = figures
                print(json.dumps({f"{case}/{name}": figures}), file=sys.stderr, flush=True)
    emit(result, args.out)


if __name__ == "__main__":
    main()
