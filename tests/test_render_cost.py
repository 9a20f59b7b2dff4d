"""Render-cost cuts keep the image's light, and the bench's profile can see Cycles' stages."""

from __future__ import annotations

import time

import bpy
import numpy as np
import pytest

from generator.blender import compat, render, scene as blender_scene
from generator.config import RenderConfig
from generator.recipe.lighting import Lighting


def _world_lit_plane(tmp_path) -> np.ndarray:
    """Mean colour of a grey diffuse plane lit only by the bundled world, seen from above."""
    path = str(tmp_path / "view.exr")
    compat.render_to_multilayer_exr(bpy.context.scene, path)
    combined, _, _ = render.read_passes(path)
    return combined.reshape(-1, 3).mean(axis=0)


@pytest.fixture
def world_scene():
    compat.reset_to_empty_scene()
    scene = bpy.context.scene
    blender_scene.build_lighting(Lighting(area_lights=[], hdri="interior", hdri_strength=1.0, hdri_rotation_rad=0.7))
    vertices = np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], dtype=float)
    plane = blender_scene.mesh_object("plane", vertices, np.array([[0, 1, 2, 3]]))
    plane.data.materials.append(blender_scene._principled("grey", (0.5, 0.5, 0.5), 1.0, 0.0)[0])
    render.configure_cycles(scene, RenderConfig(samples=64, denoiser="none"), seed=3)
    scene.render.use_persistent_data = False  # each render rebuilds the world's importance map
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(camera)
    camera.location = (0.0, 0.0, 1.0)  # Blender cameras look down their -Z: at the plane
    scene.camera = camera
    scene.render.resolution_x, scene.render.resolution_y = 32, 24
    return scene


def test_world_importance_map_at_twice_the_hdri_width_keeps_the_world_light(world_scene, tmp_path):
    world = world_scene.world
    image = next(node.image for node in world.node_tree.nodes if node.type == "TEX_ENVIRONMENT")
    assert (world.cycles.sampling_method, world.cycles.sample_map_resolution) == ("MANUAL", 2 * image.size[0])
    ours = _world_lit_plane(tmp_path)
    world.cycles.sampling_method = "AUTOMATIC"  # Cycles' own choice: the independent estimate
    automatic = _world_lit_plane(tmp_path)
    assert ours.min() > 0.01  # the world lights the plane
    # the map only steers where rays go: the same light within the two estimates' noise
    np.testing.assert_allclose(ours, automatic, rtol=0.03)


def test_render_stats_handler_sees_cycles_stages_in_background_mode(world_scene, tmp_path):
    """bench_generate's RenderProfile times Cycles' stages by these statuses."""
    statuses = []
    handler = bpy.app.handlers.persistent(lambda status: statuses.append((time.perf_counter(), status)))
    bpy.app.handlers.render_stats.append(handler)
    try:
        _world_lit_plane(tmp_path)
    finally:
        bpy.app.handlers.render_stats.remove(handler)
    text = [status for _, status in statuses]
    assert any("Synchronizing object" in s for s in text)
    assert any("Importance map" in s for s in text)
    assert any("Sample " in s for s in text)
    assert any("Saving:" in s for s in text)  # the EXR write, reported after it
