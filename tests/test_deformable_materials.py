"""The film's Blender material (real bpy and Cycles): a clear bag is a thin wall, seen through and
lit through, while the depth and object-index passes (the labels) still see it."""

from __future__ import annotations

import numpy as np
import pytest

from generator.config import validate
from generator.library import resolve
from generator.materials import SEE_THROUGH
from generator.recipe import ObjectInstance
from generator.recipe.finishes import MaterialParams

WIDTH, HEIGHT, VIEW_M = 80, 60, 0.4  # an orthographic camera 1 m above the floor sees 0.4 x 0.3 m
BAG = {"length_m": 0.2, "width_m": 0.14, "height_m": 0.03}
BAG_Z = 0.02  # the bag's seam plane above the floor
FLOOR = {"red": ((0.8, 0.05, 0.05), -0.25), "blue": ((0.05, 0.05, 0.8), 0.25)}  # colour, centre x of each half


def _render(tmp_path, family: str | None):
    """The floor (red for x < 0, blue for x > 0) under a sun 29 degrees off vertical (its glint misses
    the camera), with a clear bag over the colour boundary or nothing; (colour, depth, index) passes."""
    import bpy

    from generator.blender import compat, scene as scene_build
    from generator.blender.render import configure_cycles, read_passes

    config = validate({"objects": {"classes": {"polybag": 1}}, "render": {"samples": 16, "denoiser": "none"}}, "film")
    compat.reset_to_empty_scene()
    scene = bpy.context.scene
    for name, (colour, x) in FLOOR.items():
        half = scene_build.mesh_object(name, [[x - 0.25, -0.3, 0], [x + 0.25, -0.3, 0], [x + 0.25, 0.3, 0],
                                              [x - 0.25, 0.3, 0]], [[0, 1, 2, 3]])
        half.data.materials.append(scene_build._principled(name, colour, 0.8, 0.0)[0])
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy, sun.data.angle, sun.rotation_euler = 3.0, 0.01, (0.5, 0.0, 0.0)
    scene.collection.objects.link(sun)
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    camera.data.type, camera.data.ortho_scale, camera.location = "ORTHO", VIEW_M, (0.0, 0.0, 1.0)
    scene.collection.objects.link(camera)
    scene.camera = camera
    configure_cycles(scene, config.render, 0)
    scene.render.resolution_x, scene.render.resolution_y = WIDTH, HEIGHT
    if family is not None:
        material = MaterialParams((0.95, 0.96, 0.97), 0.05, 0.0, family=family, ior=1.52, transmission=0.92)
        bag = ObjectInstance(7, "polybag", 15, "convex_hull", BAG, material, 0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
        scene_build.place(scene_build.build_object(bag, resolve(config)), (0.0, 0.0, BAG_Z), (1.0, 0.0, 0.0, 0.0))
    path = str(tmp_path / f"{family}.exr")
    compat.render_to_multilayer_exr(scene, path)
    return read_passes(path)


def test_a_clear_film_bag_is_seen_and_lit_through_and_still_labelled(tmp_path):
    assert "film_clear" in SEE_THROUGH  # what the depth sensors measure through (generator.pipeline)
    floor, _, _ = _render(tmp_path, None)
    rgb, depth, index = _render(tmp_path, "film_clear")
    # pixel centres on the floor, and where the bag lies over them (its seams are its outline)
    ys, xs = np.mgrid[0:HEIGHT, 0:WIDTH]
    x, y = (xs + 0.5) / WIDTH * VIEW_M - VIEW_M / 2, (HEIGHT / 2 - ys - 0.5) / WIDTH * VIEW_M
    half_l, half_w = BAG["length_m"] / 2, BAG["width_m"] / 2
    pixel = VIEW_M / WIDTH
    inside = (np.abs(x) < half_l - pixel) & (np.abs(y) < half_w - pixel)
    outside = (np.abs(x) > half_l + pixel) | (np.abs(y) > half_w + pixel)
    # the labels see the film: the object index and the depth pass stop at it
    assert (index[inside] == 7).all() and not (index[outside] == 7).any()
    middle = (np.abs(x) < half_l / 2) & (np.abs(y) < half_w / 2)  # the flat top, away from the seams' glints
    assert np.median(depth[middle]) == pytest.approx(1.0 - BAG_Z - BAG["height_m"] / 2, abs=2e-3)
    # seen through, unbent: every pixel shows the floor colour that lies straight under it
    red = rgb[..., 0] > rgb[..., 2]
    assert (red[inside] == (x[inside] < 0)).mean() > 0.97 and (red == (floor[..., 0] > floor[..., 2]))[inside].mean() > 0.97
    # lit through: the floor under the film keeps most of its light (a solid of the film's IOR
    # would shadow it, Cycles' refraction blocking the sun's shadow rays)
    brightness = rgb.sum(axis=2)
    assert np.median(brightness[middle]) > 0.85 * np.median(floor.sum(axis=2)[middle])
