"""Hand-placed scenes through a real render (bpy, Cycles at tiny resolution), no physics.

The objects are put where we want them; the expected labels come from the boxes' corners
projected with the view's camera (pixel centres inside the projected outline), not from the
label code.
"""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.path import Path as Outline
from scipy.spatial import ConvexHull

from generator.config import validate
from tests.conftest import read_json

CONFIG = {
    "dataset": {"scenes": 1, "views_per_scene": 1, "seed": 11, "min_visible_pixels": 20},
    "camera": {"width": 160, "height": 120, "elevation_deg": [90, 90], "distance_m": [0.7, 0.7],
               "look_at_jitter_m": 0.0},
    "objects": {"count": [2, 2], "classes": {"box": 1}},
    "render": {"samples": 1, "denoiser": "none"},
}


def render_by_hand(tmp_path, place) -> dict:
    """Build the recipe's scene, put each object where ``place(recipe, instance)`` says (position,
    wxyz quaternion), render and label it as a one-scene dataset; returns the COCO file."""
    from generator import pipeline
    from generator.blender import backend, compat, scene as scene_build
    from generator.recipe import sample_scene_recipe
    from generator.records import PhysicsResult

    config = validate(CONFIG, "hand-placed")
    recipe = sample_scene_recipe(config, 0)
    compat.reset_to_empty_scene()
    built = backend.build_scene(recipe)
    poses = {}
    for inst in recipe.objects:
        scene_build.place(built.objects[inst.instance_id], *place(recipe, inst))
        poses[inst.instance_id] = scene_build.object_matrix_world(built.objects[inst.instance_id])
    import bpy

    physics = PhysicsResult(poses, [], [], 0.0)
    pipeline.generate_open_scene(config, recipe, bpy.context.scene, physics, tmp_path / "ds")
    return read_json(tmp_path / "ds" / "annotations.json"), recipe, poses


def outline_pixels(corners_world, image) -> np.ndarray:
    """Pixel centres inside the outline of a convex body's corners seen by the image's camera."""
    K, T = np.array(image["camera"]["K"]), np.array(image["camera"]["T_cam_from_world"])
    cam = corners_world @ T[:3, :3].T + T[:3, 3]
    uv = cam[:, :2] / cam[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    hull = Outline(uv[ConvexHull(uv).vertices])
    v, u = np.mgrid[0:image["height"], 0:image["width"]] + 0.5
    return hull.contains_points(np.column_stack([u.ravel(), v.ravel()])).reshape(image["height"], image["width"])


def test_two_boxes_stacked_through_a_real_render(tmp_path):
    def extents(inst):
        return np.ptp(inst.mesh().vertices, axis=0)

    def place(recipe, inst):
        bottom, top = sorted(recipe.objects, key=lambda i: -np.prod(extents(i)[:2]))
        z = recipe.bin.floor_z() + extents(bottom)[2] / 2
        if inst is top:
            z += extents(bottom)[2] / 2 + extents(top)[2] / 2
        return (0.0, 0.0, z), (1.0, 0.0, 0.0, 0.0)

    coco, recipe, poses = render_by_hand(tmp_path, place)
    [image] = coco["images"]
    bottom, top = sorted(recipe.objects, key=lambda i: -np.prod(np.ptp(i.mesh().vertices, axis=0)[:2]))
    corners = {}
    for inst in (bottom, top):
        lo, hi = inst.mesh().bounds
        box = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        corners[inst.instance_id] = box + poses[inst.instance_id][:3, 3]
    seen = {i: outline_pixels(c, image) for i, c in corners.items()}
    anns = {a["instance_id"]: a for a in coco["annotations"]}
    assert set(anns) == {bottom.instance_id, top.instance_id}
    a_bottom, a_top = anns[bottom.instance_id], anns[top.instance_id]
    hidden = seen[bottom.instance_id] & seen[top.instance_id]
    assert hidden.sum() > 100 and hidden.sum() < seen[bottom.instance_id].sum()  # a real, partial cover
    # silhouette pixels may go either way (Cycles' first sample is jittered inside the pixel)
    assert a_top["area"] == pytest.approx(seen[top.instance_id].sum(), rel=0.08)
    assert a_top["occlusion"] == 0.0 and a_top["layer"] == 0
    assert a_bottom["occlusion"] == pytest.approx(hidden.sum() / seen[bottom.instance_id].sum(), abs=0.03)
    assert a_bottom["layer"] == 1 and a_bottom["complete"] and a_bottom["num_fragments"] == 1
    [edge] = image["occlusion_edges"]
    assert (edge["occluder"], edge["occluded"]) == (a_top["id"], a_bottom["id"])
    # straight down, both top faces are planes of constant depth: they differ by the top box's height
    assert edge["depth_diff"] == pytest.approx(np.ptp(top.mesh().vertices[:, 2]), abs=1e-4)
    index = image["annotation_ids"]
    assert image["relation_matrix"][index.index(a_top["id"])][index.index(a_bottom["id"])] == 1
    assert image["difficulty"] == 4  # both complete, but the class (box) repeats


def test_a_view_with_no_object_through_a_real_render(tmp_path):
    def place(recipe, inst):  # far outside the camera's view
        return (5.0 + inst.instance_id, 5.0, 0.5), (1.0, 0.0, 0.0, 0.0)

    coco, _, _ = render_by_hand(tmp_path, place)
    [image] = coco["images"]
    assert coco["annotations"] == []
    assert image["difficulty"] == 0
    assert image["annotation_ids"] == [] and image["relation_matrix"] == [] and image["occlusion_edges"] == []
    order = read_json(tmp_path / "ds" / "scenes" / "000000" / "order_000.json")
    assert order["objects"] == [] and order["difficulty"] == 0
