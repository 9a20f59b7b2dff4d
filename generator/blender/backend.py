"""One scene through Blender: build it, drop the objects, render every view.

Returns plain records (``generator.records``); nothing after this touches ``bpy``.
"""

from __future__ import annotations

import time
from typing import Iterator

import bpy
import numpy as np

from generator.blender import compat, physics, render, scene as scene_build
from generator.config import Config
from generator.recipe import SceneRecipe
from generator.records import PhysicsResult, RemovedObject, RenderedView, SceneError

FLOOR_TOLERANCE_M = 0.01  # a centre of mass this far below the floor top has fallen through


def _world_vertices(obj) -> np.ndarray:
    mesh = obj.data
    local = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", local)
    local = local.reshape(-1, 3)
    m = np.array(obj.matrix_world)
    return local @ m[:3, :3].T + m[:3, 3]


def _outside_bin_reason(position: np.ndarray, recipe: SceneRecipe) -> str | None:
    b = recipe.bin
    rim_x, rim_y = b.inner_rim_half_extents()
    if abs(position[0]) > rim_x or abs(position[1]) > rim_y:  # centre of mass outside the inner rim
        return "outside the bin"
    if position[2] < b.floor_thickness_m - FLOOR_TOLERANCE_M:
        return "below the bin floor"
    return None


def build_and_drop(recipe: SceneRecipe, config: Config) -> tuple[object, PhysicsResult, float]:
    """Reset Blender, build the scene and run the drop; returns (scene, physics result, build seconds)."""
    start = time.perf_counter()
    with compat.silenced_output():  # Cycles' one-off device probing chatter
        compat.reset_to_empty_scene()
    scene = bpy.context.scene
    bin_obj = scene_build.build_bin(recipe)
    table_obj = scene_build.build_table(recipe)
    scene_build.build_lighting(recipe.lighting)
    objects = {inst.instance_id: scene_build.build_object(inst) for inst in recipe.objects}
    build_seconds = time.perf_counter() - start

    start = time.perf_counter()
    passive = {bin_obj: "MESH", table_obj: "BOX"}
    bodies = {objects[i.instance_id].name: physics.BodyParams(i.mass_kg(), i.friction()) for i in recipe.objects}
    dropped: list = []
    waves = []
    for wave in sorted({i.wave for i in recipe.objects}):
        base = recipe.bin.height_m
        if dropped:
            base = max(base, max(float(_world_vertices(o)[:, 2].max()) for o in dropped))
        members = [i for i in recipe.objects if i.wave == wave]
        for inst in members:
            x, y, dz = inst.spawn_offset
            scene_build.place(objects[inst.instance_id], (x, y, base + dz), inst.spawn_quaternion)
            dropped.append(objects[inst.instance_id])
        with compat.silenced_output():
            report = physics.simulate_wave(scene, dropped, bodies, passive, config.physics, wave)
        waves.append({"wave": report.wave, "frames": report.frames, "settled": report.settled})

    poses, removed = {}, []
    for inst in recipe.objects:
        obj = objects[inst.instance_id]
        pose = scene_build.object_matrix_world(obj)
        reason = _outside_bin_reason(pose[:3, 3], recipe)
        if reason:
            removed.append(RemovedObject(inst.instance_id, reason))
            for part in list(obj.children):
                bpy.data.objects.remove(part, do_unlink=True)
            bpy.data.objects.remove(obj, do_unlink=True)
        else:
            poses[inst.instance_id] = pose
    if not poses:
        raise SceneError(f"scene {recipe.scene_id}: every object ended outside the bin")
    return scene, PhysicsResult(poses, removed, waves, time.perf_counter() - start), build_seconds


def render_views(scene, recipe: SceneRecipe, config: Config, scratch_dir: str) -> Iterator[RenderedView]:
    """Render the recipe's views one by one (persistent data keeps the scene between them)."""
    with compat.silenced_output():
        render.configure_cycles(scene, config.render, seed=recipe.scene_id)
    camera = scene.camera or render.create_camera(scene, recipe.views[0].intrinsics, config.camera)
    for view in recipe.views:
        yield render.render_view(scene, camera, view, scratch_dir)


def blender_version() -> str:
    return compat.BLENDER_VERSION_STRING
