"""Deformable items: a wave of sheets draped by Blender's cloth solver onto a pile that holds still,
then frozen into passive colliders of their settled shape."""

from __future__ import annotations

from collections import deque
from typing import Callable

import bpy
import numpy as np

from generator.config import PhysicsConfig
from generator.library.templates import ClothParams

CLOTH = "binsynth_cloth"
COLLISION = "binsynth_collision"
# Blender's cloth advances 1/25 s of its own clock per frame at time scale 1, whatever the scene's
# frame rate: scaled so that a cloth frame lasts 1 / physics.cloth_fps.
CLOTH_BASE_FPS = 25.0
# A collider's own share of the collision distance (Blender adds it to the sheet's distance_min);
# the sheet's thickness carries the rest. Blender's default, 2 cm, would float bags off everything.
COLLIDER_THICKNESS_M = 0.001
# Vertex masses are given to the solver in grams. Its defaults (0.3 a vertex, stiffness 15) are made
# for masses of that size; at a bag's real few hundredths of a gram a vertex (in kg) a damping of the
# solver's own outweighs gravity: measured on 5.0.1, a 30 g pouch of 386 vertices fell at 0.1 m/s
# and lay on a box's edge as stiff as a board, while in grams it falls (at about half of free
# fall's speed) and drapes. The stiffnesses are the template's, in Blender's units for these masses.
CLOTH_MASS_UNIT = 1000.0


def world_vertices(obj, evaluated: bool = True) -> np.ndarray:
    """(V, 3) world-space vertices of ``obj``: of its evaluated mesh (the cloth's current shape) or
    of its mesh data."""
    source = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()) if evaluated else obj
    mesh = source.data
    local = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", local)
    m = np.array(obj.matrix_world)
    return local.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]


def add_collider(obj, friction: float) -> None:
    """A Collision modifier (once: a frozen sheet keeps its own), so cloth collides with ``obj`` with
    ``friction``: Blender takes a sheet's friction on a collider from the collider (measured on
    5.0.1: the sheet's own setting changed nothing; at Blender's default, 5, a pouch slid off a box
    it overhung, at 40 it stayed on)."""
    if obj.modifiers.get(COLLISION) is None:
        obj.modifiers.new(COLLISION, "COLLISION")
        obj.collision.thickness_outer = COLLIDER_THICKNESS_M
        obj.collision.thickness_inner = COLLIDER_THICKNESS_M
    obj.collision.cloth_friction = friction


def remove_collider(obj) -> None:
    modifier = obj.modifiers.get(COLLISION)
    if modifier is not None:
        obj.modifiers.remove(modifier)


def make_cloth(obj, params: ClothParams, mass_kg: float, cfg: PhysicsConfig, frames: int) -> None:
    """Give ``obj`` (a sheet at its spawn pose) Blender's Cloth modifier for ``frames`` frames. No
    Collision modifier while it moves: it is the only moving sheet (its collider comes once frozen)."""
    modifier = obj.modifiers.new(CLOTH, "CLOTH")
    settings, collision = modifier.settings, modifier.collision_settings
    settings.quality = cfg.cloth_quality
    settings.time_scale = CLOTH_BASE_FPS / cfg.cloth_fps
    settings.mass = mass_kg * CLOTH_MASS_UNIT / len(obj.data.vertices)  # Blender's mass is per vertex
    settings.air_damping = 0.0
    settings.tension_stiffness = params.tension_stiffness
    settings.compression_stiffness = params.compression_stiffness
    settings.shear_stiffness = params.shear_stiffness
    settings.bending_stiffness = params.bending_stiffness
    closed = _closed(obj)
    settings.use_pressure = closed and params.pressure > 0
    settings.uniform_pressure_force = params.pressure
    collision.collision_quality = cfg.cloth_collision_quality
    collision.distance_min = params.thickness_m
    # An open sheet folds onto itself: without self-collision its film would pass through itself.
    # A closed bag's faces are kept apart by its pressure (without, they may pass through each
    # other as it flattens); self-collision on a closed sheet threw it off at once (5.0.1).
    collision.use_self_collision = not closed
    collision.self_distance_min = params.thickness_m
    collision.self_friction = params.friction
    modifier.point_cache.frame_start = 1
    modifier.point_cache.frame_end = frames + 1


def _closed(obj) -> bool:
    """Whether every edge of the sheet borders exactly two faces (a sealed bag, not a cloth)."""
    mesh = obj.data
    corners = np.empty(len(mesh.loops), dtype=np.int64)
    mesh.loops.foreach_get("edge_index", corners)
    return bool((np.bincount(corners, minlength=len(mesh.edges)) == 2).all())


def remove_cloth(obj) -> None:
    modifier = obj.modifiers.get(CLOTH)
    if modifier is not None:
        obj.modifiers.remove(modifier)


def freeze(obj, vertices: np.ndarray) -> None:
    """Make ``vertices`` (the sheet's settled (V, 3) world shape) its mesh, at an identity transform,
    without its cloth."""
    remove_cloth(obj)
    obj.matrix_world = np.identity(4).tolist()
    obj.data.vertices.foreach_set("co", vertices.ravel())
    obj.data.update()


def calm(window: np.ndarray, cfg: PhysicsConfig) -> bool:
    """Whether a sheet stayed calm over ``window`` ((frames, V, 3) positions of its vertices, the
    oldest first): its vertices strayed from where they were at the window's start on average no
    further than moving at ``cloth_settle_speed`` for the whole window would take them. The mean,
    not the worst vertex: film at a contact keeps fluttering (measured on 5.0.1, a flattened pouch
    on the bin floor: its centroid moved 0.2 mm over 8 frames, its vertices 3 mm on average and up
    to 14 mm, for hundreds of frames, each slower than the last as the contacts grew)."""
    seconds = (len(window) - 1) / cfg.cloth_fps
    stray = np.linalg.norm(window - window[0], axis=2).max(axis=0)
    return bool(stray.mean() < cfg.cloth_settle_speed * seconds)


def simulate(scene, sheet, cfg: PhysicsConfig, gone: Callable[[np.ndarray], np.ndarray]) -> tuple[int, bool]:
    """Step the frames from 1 (the sheet's spawn shape) until it has stayed calm (``calm``) over the
    last ``settle_frames`` frames or left the bin (``gone``: (n, 3) positions -> mask, here of its
    vertex centroid), within ``max_frames``; the sheet is left at its last frame. Returns (frames
    run, settled)."""
    scene.render.fps, scene.render.fps_base = cfg.cloth_fps, 1.0
    scene.frame_start, scene.frame_end = 1, cfg.max_frames + 1
    scene.frame_set(1)
    window = deque([world_vertices(sheet)], maxlen=cfg.settle_frames + 1)
    frame = 1
    while frame <= cfg.max_frames:
        frame += 1
        scene.frame_set(frame)
        window.append(world_vertices(sheet))
        # not over a window from the spawn frame: a sheet starting at rest strays little in its first frames
        if frame > window.maxlen and (calm(np.array(window), cfg) or gone(window[-1].mean(axis=0)[None])[0]):
            return frame - 1, True
    return frame - 1, False
