"""The stored K and camera pose reproduce Blender's own projection exactly, and renders with fx != fy
(non-square pixels) agree with it across views."""

from __future__ import annotations

import numpy as np
import pytest

from generator.geometry.camera import Intrinsics, look_at, project


@pytest.mark.parametrize("intr", [
    Intrinsics(640, 480, 533.3, 533.3, 320.0, 240.0),
    Intrinsics(320, 240, 300.0, 280.0, 150.5, 131.0),  # non-square pixels, off-centre principal point
    Intrinsics(200, 300, 250.0, 270.0, 95.0, 160.0),  # portrait, fy > fx
])
def test_K_matches_blender_projection(intr):
    import bpy
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    from generator.blender import render
    from generator.blender.compat import reset_to_empty_scene
    from generator.config import CameraConfig
    from generator.recipe import View

    reset_to_empty_scene()
    scene = bpy.context.scene
    camera = render.create_camera(scene, intr, CameraConfig())
    T_world_from_cam = look_at(np.array([0.3, -0.2, 1.1]), np.array([0.02, 0.01, 0.05]))
    render.place_camera(camera, View(0, intr, T_world_from_cam))
    bpy.context.view_layer.update()

    rng = np.random.default_rng(0)
    points = rng.uniform([-0.3, -0.2, 0.0], [0.3, 0.2, 0.2], size=(50, 3))
    ours, z = project(intr.K, np.linalg.inv(T_world_from_cam), points)
    blender = []
    for p in points:
        ndc = world_to_camera_view(scene, camera, Vector(p))
        blender.append((ndc.x * intr.width, (1.0 - ndc.y) * intr.height, ndc.z))
    blender = np.array(blender)
    assert np.abs(ours - blender[:, :2]).max() < 1e-3  # pixels
    assert np.abs(z - blender[:, 2]).max() < 1e-6  # planar depth, metres


def _interior(instance: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood shows the same instance (the first sample jitters edges)."""
    h, w = instance.shape
    padded = np.pad(instance, 1, mode="edge")
    same = np.ones(instance.shape, bool)
    for dy in range(3):
        for dx in range(3):
            same &= padded[dy:dy + h, dx:dx + w] == instance
    return same


def cross_view_check(source: tuple, target: tuple, tol_m: float = 0.002) -> dict[str, float]:
    """Object pixels of ``source`` back-projected with its K and pose, projected into ``target``.

    A surface point seen by one camera cannot lie in front of the surface another camera sees along
    the same ray, so ``in_front`` must be ~0; points at the target's depth are ``seen`` there, and
    must land on the same instance (``agree``). Each view is (K, T_cam_from_world, depth, instance).
    Checked with fy replaced by fx, views rendered with fx 150, fy 125 put 24-70% of the points in front.
    """
    from generator.geometry.camera import backproject

    K_a, T_a, depth_a, inst_a = source
    K_b, T_b, depth_b, inst_b = target
    h, w = depth_b.shape
    chosen = (depth_a > 0) & (inst_a > 0) & _interior(inst_a)
    uv, z = project(K_b, T_b, backproject(depth_a, K_a, np.linalg.inv(T_a))[chosen])
    ids = inst_a[chosen]
    # the 2 x 2 pixel centres around each projected point bracket the target's surface there
    x0, y0 = np.floor(uv[:, 0] - 0.5).astype(int), np.floor(uv[:, 1] - 0.5).astype(int)
    inside = (x0 >= 0) & (x0 < w - 1) & (y0 >= 0) & (y0 < h - 1) & (z > 0)
    x0, y0, z, ids = x0[inside], y0[inside], z[inside], ids[inside]
    corners = [(y0 + j, x0 + i) for j in (0, 1) for i in (0, 1)]
    depth4 = np.stack([depth_b[c] for c in corners], axis=1)
    depth4 = np.where(depth4 > 0, depth4, np.inf)
    inst4 = np.stack([inst_b[c] for c in corners], axis=1)
    in_front = z < depth4.min(axis=1) - tol_m
    seen = ~in_front & (z <= depth4.max(axis=1) + tol_m)
    agree = (inst4[seen] == ids[seen][:, None]).any(axis=1)
    return {"points": len(z), "in_front": in_front.mean(), "seen": seen.mean(), "agree": agree.mean()}


def assert_views_agree(dataset, K_expected: np.ndarray) -> list[dict]:
    """Every ordered pair of views of every scene passes :func:`cross_view_check`."""
    import json

    from generator.io.images import read_depth_exr, read_instance_png

    coco = json.loads((dataset / "annotations.json").read_text(encoding="utf-8"))
    by_scene: dict[int, list] = {}
    for image in coco["images"]:
        K = np.array(image["camera"]["K"])
        np.testing.assert_allclose(K, K_expected, rtol=0, atol=1e-6)
        depth = read_depth_exr(dataset / image["depth_file"])
        instance = read_instance_png(dataset / image["instance_file"]).astype(np.int64)
        assert depth.shape == instance.shape == (image["height"], image["width"])
        by_scene.setdefault(image["scene_id"], []).append(
            (K, np.array(image["camera"]["T_cam_from_world"]), depth, instance))
    results = []
    for views in by_scene.values():
        assert len(views) >= 2
        for a, source in enumerate(views):
            for b, target in enumerate(views):
                if a != b:
                    r = cross_view_check(source, target)
                    assert r["points"] > 300, r
                    assert r["in_front"] < 0.005 and r["seen"] > 0.8 and r["agree"] > 0.995, r
                    results.append(r)
    return coco["images"]


def generate_with_camera(tmp_path, camera: dict, views: int = 2, samples: int = 1):
    from generator.config import validate
    from tests.conftest import TINY_CONFIG, generate_dataset

    raw = {**TINY_CONFIG, "dataset": {**TINY_CONFIG["dataset"], "scenes": 1, "views_per_scene": views},
           # the tiny config's resolution would contradict a calibration file's
           "camera": {**{k: v for k, v in TINY_CONFIG["camera"].items() if k not in ("width", "height")}, **camera},
           "render": {**TINY_CONFIG["render"], "samples": samples}}
    out = tmp_path / "dataset"
    config = validate(raw, "test config")
    generate_dataset(config, out)
    return out, config


@pytest.mark.parametrize("camera, views", [
    # a real calibration at full resolution (fx != fy by 0.07%, off-centre principal point)
    ({"width": 640, "height": 480, "fx": 615.3, "fy": 615.7, "cx": 322.1, "cy": 238.9}, 2),
    # strongly non-square pixels, so a wrong fy could not pass the cross-view check
    ({"width": 160, "height": 120, "fx": 150.0, "fy": 125.0, "cx": 75.3, "cy": 66.2}, 3),
], ids=["calibrated_640x480", "fx_gt_fy_160x120"])
def test_non_square_pixels_render_and_depth_reprojects_across_views(tmp_path, camera, views):
    out, config = generate_with_camera(tmp_path, camera, views)
    K = np.array([[camera["fx"], 0, camera["cx"]], [0, camera["fy"], camera["cy"]], [0, 0, 1]])
    images = assert_views_agree(out, K)
    assert len(images) == views
    assert all("calibration" not in image["camera"] for image in images)  # no file, no record


def test_the_one_projection_agrees_with_the_homogeneous_pinhole_form():
    from generator.geometry.camera import project_camera

    rng = np.random.default_rng(5)
    K = np.array([[615.3, 0.0, 322.1], [0.0, 615.7, 238.9], [0.0, 0.0, 1.0]])
    points = rng.uniform([-0.3, -0.2, 0.4], [0.3, 0.2, 2.0], (500, 3))
    homogeneous = (points @ K.T)[:, :2] / points[:, 2:3]
    assert np.allclose(project_camera(K, points), homogeneous, rtol=0, atol=1e-9)
    assert project_camera(K, points.reshape(50, 10, 3)).shape == (50, 10, 2)  # any leading shape (triangles)
    orthographic = project_camera(K, points, orthographic=True)
    assert np.allclose(orthographic, points[:, :2] * [615.3, 615.7] + [322.1, 238.9])
