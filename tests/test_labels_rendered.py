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


def render_by_hand(tmp_path, place):
    """Build the recipe's scene, put the objects where ``place(recipe, meshes)`` says ({instance_id:
    (position, wxyz quaternion)}), render and label it as a one-scene dataset.

    Returns (COCO file, poses, object-frame meshes), keyed by instance_id."""
    import bpy

    from generator import pipeline
    from generator.blender import backend, compat, scene as scene_build
    from generator.library import resolve
    from generator.recipe import sample_scene_recipe
    from generator.backend import PhysicsResult

    config = validate(CONFIG, "hand-placed")
    library = resolve(config)
    recipe = sample_scene_recipe(config, library, 0)
    compat.reset_to_empty_scene()
    built = backend.build_scene(recipe, library)
    meshes = {inst.instance_id: library.mesh(inst.template, inst.dimensions) for inst in recipe.objects}
    poses = {}
    for instance_id, (position, quaternion) in place(recipe, meshes).items():
        scene_build.place(built.objects[instance_id], position, quaternion)
        poses[instance_id] = scene_build.object_matrix_world(built.objects[instance_id])
    physics = PhysicsResult(poses, [], [], 0.0)
    pipeline.generate_open_scene(config, library, recipe, bpy.context.scene, physics, tmp_path / "ds", backend=backend)
    return read_json(tmp_path / "ds" / "annotations.json"), poses, meshes


def outline_pixels(corners_world, image) -> np.ndarray:
    """Pixel centres inside the outline of a convex body's corners seen by the image's camera."""
    K, T = np.array(image["camera"]["K"]), np.array(image["camera"]["T_cam_from_world"])
    cam = corners_world @ T[:3, :3].T + T[:3, 3]
    uv = cam[:, :2] / cam[:, 2:3] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    hull = Outline(uv[ConvexHull(uv).vertices])
    v, u = np.mgrid[0:image["height"], 0:image["width"]] + 0.5
    return hull.contains_points(np.column_stack([u.ravel(), v.ravel()])).reshape(image["height"], image["width"])


def test_two_boxes_stacked_through_a_real_render(tmp_path):
    def order(meshes):  # the larger footprint below, the other box resting on it
        return sorted(meshes, key=lambda i: -np.prod(np.ptp(meshes[i].vertices, axis=0)[:2]))

    def place(recipe, meshes):
        bottom, top = order(meshes)
        height = {i: np.ptp(m.vertices[:, 2]) for i, m in meshes.items()}
        z = recipe.bin.floor_z() + height[bottom] / 2
        upright = (1.0, 0.0, 0.0, 0.0)
        return {bottom: ((0.0, 0.0, z), upright), top: ((0.0, 0.0, z + height[bottom] / 2 + height[top] / 2), upright)}

    coco, poses, meshes = render_by_hand(tmp_path, place)
    [image] = coco["images"]
    bottom_id, top_id = order(meshes)
    corners = {}
    for instance_id in (bottom_id, top_id):
        lo, hi = meshes[instance_id].bounds
        box = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        corners[instance_id] = box + poses[instance_id][:3, 3]
    seen = {i: outline_pixels(c, image) for i, c in corners.items()}
    anns = {a["instance_id"]: a for a in coco["annotations"]}
    assert set(anns) == {bottom_id, top_id}
    a_bottom, a_top = anns[bottom_id], anns[top_id]
    hidden = seen[bottom_id] & seen[top_id]
    assert hidden.sum() > 100 and hidden.sum() < seen[bottom_id].sum()  # a real, partial cover
    # silhouette pixels may go either way (Cycles' first sample is jittered inside the pixel)
    assert a_top["area"] == pytest.approx(seen[top_id].sum(), rel=0.08)
    assert a_top["occlusion"] == 0.0 and a_top["layer"] == 0
    assert a_bottom["occlusion"] == pytest.approx(hidden.sum() / seen[bottom_id].sum(), abs=0.03)
    assert a_bottom["layer"] == 1 and a_bottom["complete"] and a_bottom["num_fragments"] == 1
    [edge] = image["occlusion_edges"]
    assert (edge["occluder"], edge["occluded"]) == (a_top["id"], a_bottom["id"])
    # straight down, both top faces are planes of constant depth: they differ by the top box's height
    assert edge["depth_diff"] == pytest.approx(np.ptp(meshes[top_id].vertices[:, 2]), abs=1e-4)
    index = image["annotation_ids"]
    assert image["relation_matrix"][index.index(a_top["id"])][index.index(a_bottom["id"])] == 1
    assert image["difficulty"] == 4  # both complete, but the class (box) repeats


def test_a_view_with_no_object_through_a_real_render(tmp_path):
    def place(recipe, meshes):  # far outside the camera's view
        return {i: ((5.0 + i, 5.0, 0.5), (1.0, 0.0, 0.0, 0.0)) for i in meshes}

    coco, _, _ = render_by_hand(tmp_path, place)
    [image] = coco["images"]
    assert coco["annotations"] == []
    assert image["difficulty"] == 0
    assert image["annotation_ids"] == [] and image["relation_matrix"] == [] and image["occlusion_edges"] == []
    order = read_json(tmp_path / "ds" / "scenes" / "000000" / "order_000.json")
    assert order["objects"] == [] and order["difficulty"] == 0
