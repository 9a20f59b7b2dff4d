"""One scene through Blender: build it, drop the objects, render every view.

Returns plain records (``generator.records``); nothing after this touches ``bpy``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Iterator

import bpy
import numpy as np

from generator.blender import compat, physics, render, scene as scene_build
from generator.config import Config
from generator.library import Library
from generator.recipe import SceneRecipe
from generator.records import PhysicsResult, RemovedObject, RenderedView, SceneError

FLOOR_TOLERANCE_M = 0.01  # a centre of mass this far below the floor top has fallen through
ROLE_PROPERTY = "binsynth_role"  # set by the add-on's panel on objects of an authored scene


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
    cx, cy = b.centre_xy()
    if abs(position[0] - cx) > rim_x or abs(position[1] - cy) > rim_y:  # centre of mass outside the inner rim
        return "outside the bin"
    if position[2] < b.floor_z() - FLOOR_TOLERANCE_M:
        return "below the bin floor"
    return None


def build_and_drop(recipe: SceneRecipe, config: Config, library: Library) -> tuple[object, PhysicsResult, float]:
    """Reset Blender, build the scene and run the drop; returns (scene, physics result, build seconds)."""
    start = time.perf_counter()
    with compat.silenced_output():  # Cycles' one-off device probing chatter
        if recipe.bin.template_blend:
            compat.open_blend(recipe.bin.template_blend)
        else:
            compat.reset_to_empty_scene()
    scene = bpy.context.scene
    built = build_scene(recipe, library)
    build_seconds = time.perf_counter() - start
    return scene, drop(scene, built, recipe, config, library), build_seconds


@dataclass
class BuiltScene:
    bin: object
    table: object | None
    objects: dict  # instance_id -> Blender object, at the origin until dropped


def tagged(scene, role: str) -> list:
    """Objects of an authored scene tagged with ``role`` in the add-on (custom property binsynth_role)."""
    return [o for o in scene.objects if o.get(ROLE_PROPERTY) == role]


def build_scene(recipe: SceneRecipe, library: Library) -> BuiltScene:
    """Bin, table, lights and the (not yet placed) objects, added to the current scene. With a scene
    template the current scene is the template: its tagged bin and table (and lights) are used."""
    template = recipe.bin.template()
    if template is None:
        bin_obj, table_obj = scene_build.build_bin(recipe), scene_build.build_table(recipe)
    else:
        scene = bpy.context.scene
        bins, tables = tagged(scene, "bin"), tagged(scene, "table")
        if len(bins) != 1:
            raise SceneError(f"{template.blend}: {len(bins)} objects are tagged as bin; tag exactly one")
        bin_obj, table_obj = bins[0], (tables[0] if tables else None)
        for marker in tagged(scene, "spawn_volume"):  # a volume to spawn in, not a thing to see
            marker.hide_render = True
    if template is None or not template.has_lights:
        scene_build.build_lighting(recipe.lighting)
    return BuiltScene(bin_obj, table_obj,
                      {inst.instance_id: scene_build.build_object(inst, library) for inst in recipe.objects})


def drop(scene, built: BuiltScene, recipe: SceneRecipe, config: Config, library: Library) -> PhysicsResult:
    """Drop the objects wave by wave; objects that end outside the bin are deleted and reported."""
    objects = built.objects
    start = time.perf_counter()
    # Bullet's BOX is centred on the origin: right for the procedural table, not for an authored one.
    passive = {built.bin: "MESH"}
    if built.table is not None:
        passive[built.table] = "MESH" if recipe.bin.template_blend else "BOX"
    bodies = {objects[i.instance_id].name: physics.BodyParams(library.mass_kg(i.template, i.dimensions),
                                                              library.template(i.template).friction)
              for i in recipe.objects}
    dropped: list = []
    waves = []
    for wave in sorted({i.wave for i in recipe.objects}):
        base = recipe.bin.rim_z()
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
    return PhysicsResult(poses, removed, waves, time.perf_counter() - start)


def render_views(scene, recipe: SceneRecipe, config: Config, scratch_dir: str) -> Iterator[RenderedView]:
    """Render the recipe's views one by one (persistent data keeps the scene between them)."""
    with compat.silenced_output():
        render.configure_cycles(scene, config.render, seed=recipe.scene_id)
    # A camera of binsynth's own, set to the config's intrinsics whatever the open scene holds
    # (the add-on reuses it across renders, after the settings may have changed).
    camera = scene.objects.get(render.RENDER_CAMERA) or render.create_camera(scene, recipe.views[0].intrinsics, config.camera)
    render.set_intrinsics(scene, camera, recipe.views[0].intrinsics, config.camera)
    for view in recipe.views:
        yield render.render_view(scene, camera, view, scratch_dir, config.camera, recipe.bin)


def blender_version() -> str:
    return compat.BLENDER_VERSION_STRING
