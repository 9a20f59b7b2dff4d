"""Benchmark: masks and layout labels of one 1280x720 view with 30 objects vs its Cycles render.

Prints one JSON line: render seconds (default render settings), label seconds (visible, unoccluded
and amodal masks, occlusion edges, relation matrix, layers, difficulty, keypoints, poses, RLE
encoding) and their ratio; plus the gravity layout of the scene.

    .venv/bin/python bench/bench_labels.py
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from generator.config import validate  # noqa: E402

CONFIG = {
    "dataset": {"scenes": 1, "views_per_scene": 1, "seed": 30},
    "camera": {"width": 1280, "height": 720, "fx": 1000.0, "fy": 1000.0},
    "objects": {"count": [30, 30]},
}


def main() -> None:
    from generator import pipeline
    from generator.blender import backend
    from generator.labels.annotate import label_view
    from generator.labels.gravity import gravity_layout
    from generator.labels.masks import view_masks
    from generator.library import resolve
    from generator.recipe import sample_scene_recipe

    config = validate(CONFIG, "bench")
    library = resolve(config, "bench")
    recipe = sample_scene_recipe(config, library, 0)
    scene, physics, _ = backend.build_and_drop(recipe, config, library)
    with tempfile.TemporaryDirectory() as scratch:
        rendered = next(iter(backend.render_views(scene, recipe, config, scratch)))
    view = recipe.views[0]

    start = time.perf_counter()
    meshes, bin_mesh, objects = pipeline.scene_geometry(recipe, physics, library)
    scene_setup = time.perf_counter() - start
    runs = []
    for _ in range(3):
        start = time.perf_counter()
        masks = view_masks(rendered.instance_map, meshes, bin_mesh, view.intrinsics.K, view.T_cam_from_world)
        labels = label_view(rendered.instance_map, rendered.depth, masks, objects, view.intrinsics.K,
                            view.T_cam_from_world, config.dataset.min_visible_pixels, config.labels)
        runs.append(time.perf_counter() - start)
    start = time.perf_counter()
    gravity = gravity_layout(meshes, *recipe.bin.inner_rim_half_extents(), config.labels)
    gravity_s = time.perf_counter() - start
    label_s = min(runs)
    print(json.dumps({
        "bench": "labels_1280x720_30obj",
        "objects_kept": len(physics.poses),
        "annotated": len(labels.objects),
        "edges": len(labels.edges),
        "difficulty": labels.difficulty,
        "render_s": round(rendered.render_seconds, 3),
        "labels_s_per_view": round(label_s, 4),
        "labels_share_of_render": round(label_s / rendered.render_seconds, 4),
        "scene_geometry_s": round(scene_setup, 4),
        "gravity_layout_s_per_scene": round(gravity_s, 4),
        "gravity_objects": len(gravity.instance_ids),
    }, sort_keys=True))


if __name__ == "__main__":
    main()
