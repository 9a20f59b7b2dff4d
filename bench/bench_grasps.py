"""Benchmark: grasp labelling per scene against the scene's render time, default preset.

Generates ``--scenes`` scenes of ``render_configs/default.yaml`` (640x480, 3 views) with
``grasps.enabled`` and times the grasp labelling inside the pipeline: per scene the candidates
(sampled, or taken from the caches), the move to the world frame and the collision checks, and
per view the projection. Each scene is then labelled a second time in the same process, when
every object's candidates come from the in-memory cache (a mesh class's also from the disk
cache): that is the cost of the scene part alone. Prints one JSON line.

    .venv/bin/python bench/bench_grasps.py [--scenes 2] [--out bench/results/grasps.json]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from bench_output import emit

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--scenes", type=int, default=2)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    os.environ["BINSYNTH_CACHE_DIR"] = tempfile.mkdtemp(prefix="binsynth-grasp-cache-")  # start cold

    from generator import pipeline
    from generator.blender import backend
    from generator.config import load_config
    from generator.grasps import labelling
    from generator.library import resolve

    config = load_config(REPO / "render_configs" / "default.yaml",
                         [f"dataset.scenes={args.scenes}", "grasps.enabled=true"])
    library = resolve(config, "default.yaml")
    scenes, views = [], []
    label_scene, label_view = labelling.label_scene, labelling.label_view

    def timed_scene(recipe, physics, library_, bin_mesh, cfg):
        start = time.perf_counter()
        grasps = label_scene(recipe, physics, library_, bin_mesh, cfg)
        first = time.perf_counter() - start
        start = time.perf_counter()
        label_scene(recipe, physics, library_, bin_mesh, cfg)
        scenes.append({"scene_id": recipe.scene_id, "objects": len(physics.poses), "grasps_s": round(first, 4),
                       "grasps_cached_s": round(time.perf_counter() - start, 4),
                       **{kind: {"candidates": len(getattr(grasps, kind).score),
                                 "reachable": int(getattr(grasps, kind).reachable.sum()),
                                 "kept": int(getattr(grasps, kind).kept.sum())} for kind in labelling.KINDS}})
        return grasps

    def timed_view(*a, **k):
        start = time.perf_counter()
        result = label_view(*a, **k)
        views.append(time.perf_counter() - start)
        return result

    labelling.label_scene, labelling.label_view = timed_scene, timed_view
    with tempfile.TemporaryDirectory() as tmp:
        summary = pipeline.generate(config, library, Path(tmp) / "ds", backend=backend)
    per_view = config.dataset.views_per_scene
    renders = summary.times.render_per_view
    for k, scene in enumerate(scenes):
        render = sum(renders[k * per_view:(k + 1) * per_view])
        views_s = sum(views[k * per_view:(k + 1) * per_view])
        scene.update(render_s=round(render, 3), grasp_views_s=round(views_s, 4),
                     share_of_render=round((scene["grasps_s"] + views_s) / render, 4),
                     share_of_render_cached=round((scene["grasps_cached_s"] + views_s) / render, 4))
    result = {"bench": "grasps", "preset": "default", "views_per_scene": per_view, "scenes": scenes,
              "mean_share_of_render": round(sum(s["share_of_render"] for s in scenes) / len(scenes), 4),
              "mean_share_of_render_cached": round(sum(s["share_of_render_cached"] for s in scenes) / len(scenes), 4)}
    emit(result, args.out)


if __name__ == "__main__":
    main()
