"""The add-on's open scene: building the configured pile into it, reading it back (poses moved by
hand, tagged objects of an authored template), and the physics record kept on the scene.

The add-on's operators stay thin: they read the panel, call these, and report.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector

from generator.blender import backend
from generator.blender.backend import ROLE_PROPERTY as ROLE  # bin, table, spawn_volume, camera, light; object, collision
from generator.geometry.camera import T_CV_FROM_BLENDER
from generator.config import Config
from generator.library import Library
from generator.recipe import SceneRecipe, View, sample_scene_recipe
from generator.backend import PhysicsResult, RemovedObject, SceneError
from generator.library.authored_scene import AuthoredScene

BUILT = "binsynth_built"  # set on what the add-on built (rebuilt on every build); user-tagged objects stay
INSTANCE = "binsynth_instance"
PHYSICS = "binsynth_physics"  # the last drop's removed objects and waves, as JSON on the scene


def clear_built(scene) -> None:
    """Remove what the add-on built; the user's own (tagged) objects and cameras stay."""
    for obj in [o for o in scene.objects if o.get(BUILT)]:
        bpy.data.objects.remove(obj, do_unlink=True)


def build_open_scene(scene, config: Config, library: Library, scene_index: int):
    """(recipe, BuiltScene) of scene ``scene_index``, built into ``scene`` in place of what was built before."""
    recipe = sample_scene_recipe(config, library, scene_index)
    clear_built(scene)
    before = {o.name for o in scene.objects}
    built = backend.build_scene(recipe, library)
    roles = {built.bin.name: "bin", built.table.name: "table"}
    for instance_id, obj in built.objects.items():
        roles[obj.name] = "object"
        obj[INSTANCE] = instance_id
    for obj in scene.objects:
        if obj.name not in before:
            obj[ROLE] = roles.get(obj.name, "collision" if obj.parent else "light")
            obj[BUILT] = True
    scene.pop(PHYSICS, None)
    return recipe, built


def drop_open_scene(scene, config: Config, library: Library, scene_index: int) -> PhysicsResult:
    """Build scene ``scene_index`` and drop its objects; the outcome is kept on the scene for rendering."""
    recipe, built = build_open_scene(scene, config, library, scene_index)
    physics = backend.drop(scene, built, recipe, config, library)
    scene[PHYSICS] = json.dumps({"removed": [[r.instance_id, r.reason] for r in physics.removed],
                                 "waves": physics.waves})
    return physics


def current_physics(scene) -> PhysicsResult:
    """The poses of the built objects as they are now in the open scene (moved by hand or not)."""
    stored = json.loads(scene.get(PHYSICS, '{"removed": [], "waves": []}'))
    poses = {o[INSTANCE]: np.array(o.matrix_world, dtype=float) for o in scene.objects
             if o.get(ROLE) == "object" and o.get(BUILT)}
    if not poses:
        raise SceneError("no binsynth objects in the open scene: build the scene and drop the objects first")
    return PhysicsResult(poses, [RemovedObject(i, reason) for i, reason in stored["removed"]], stored["waves"], 0.0)


def camera_pose(camera_obj) -> np.ndarray:
    """T_world_from_cam (OpenCV axes) of a Blender camera."""
    return np.array(camera_obj.matrix_world, dtype=float) @ np.linalg.inv(T_CV_FROM_BLENDER)


def tagged_cameras(scene) -> int:
    return sum(1 for o in scene.objects if o.get(ROLE) == "camera")


def describe_open_scene(scene, blend: Path) -> AuthoredScene:
    """The AuthoredScene of the open scene's tagged objects (what a headless run will use)."""
    user = [o for o in scene.objects if not o.get(BUILT)]
    bins = [o for o in user if o.get(ROLE) == "bin" and o.type == "MESH"]
    if len(bins) != 1:
        raise SceneError(f"{len(bins)} mesh objects are tagged as bin; tag exactly one")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = bins[0].evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        mesh.calc_loop_triangles()
        vertices = np.array([v.co for v in mesh.vertices], dtype=float)
        faces = np.array([t.vertices for t in mesh.loop_triangles], dtype=np.int64)
    finally:
        evaluated.to_mesh_clear()
    world = np.array(bins[0].matrix_world, dtype=float)
    vertices = vertices @ world[:3, :3].T + world[:3, 3]
    spawn = [o for o in user if o.get(ROLE) == "spawn_volume"]
    spawn_box = None
    if spawn:
        corners = np.array([spawn[0].matrix_world @ Vector(c) for c in spawn[0].bound_box], dtype=float)
        spawn_box = (tuple(corners.min(axis=0).tolist()), tuple(corners.max(axis=0).tolist()))
    cameras = [camera_pose(o) for o in sorted(user, key=lambda o: o.name) if o.get(ROLE) == "camera" and o.type == "CAMERA"]
    has_lights = any(o.get(ROLE) == "light" for o in user)
    return AuthoredScene(blend, vertices, faces, spawn_box, cameras, has_lights)


def recipe_with_view(recipe: SceneRecipe, intrinsics, camera_obj) -> SceneRecipe:
    """The recipe with one view: ``camera_obj`` where it stands now, with the config's intrinsics."""
    return replace(recipe, views=[View(0, intrinsics, camera_pose(camera_obj))])
