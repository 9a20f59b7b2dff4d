"""The stored K and camera pose reproduce Blender's own projection exactly."""

from __future__ import annotations

import numpy as np
import pytest

from generator.camera import Intrinsics, look_at, project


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
