"""Rigid-body drop: Bullet through Blender's rigid-body world, run until everything is calm."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from generator.blender import compat
from generator.config import PhysicsConfig

@dataclass(frozen=True)
class BodyParams:
    mass_kg: float
    friction: float | None  # None: the config's


@dataclass
class WaveReport:
    wave: int
    frames: int
    settled: bool


def _speeds(prev: np.ndarray, cur: np.ndarray, fps: int) -> tuple[float, float]:
    """Largest linear (m/s) and angular (rad/s) speed over objects between two frames."""
    linear = np.linalg.norm(cur[:, :3, 3] - prev[:, :3, 3], axis=1) * fps
    relative = np.einsum("nji,njk->nik", prev[:, :3, :3], cur[:, :3, :3])
    cos = np.clip((np.trace(relative, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    return float(linear.max()), float((np.arccos(cos) * fps).max())


def _setup_body(world, obj, body_type: str, shape: str, cfg: PhysicsConfig, params: BodyParams | None = None,
                mass: bool = True) -> None:
    body = compat.rigid_body_add(world, obj, body_type)
    body.collision_shape = shape
    body.use_margin = True
    body.collision_margin = cfg.collision_margin_m
    body.friction = params.friction if params and params.friction is not None else cfg.friction
    body.restitution = cfg.restitution
    body.linear_damping = cfg.linear_damping
    body.angular_damping = cfg.angular_damping
    if params is not None and mass:
        body.mass = params.mass_kg


def simulate_wave(scene, dynamic: list, bodies: dict, passive: dict, cfg: PhysicsConfig, wave: int) -> WaveReport:
    """Drop ``dynamic`` objects from their current poses onto ``passive`` ones; leave them as static poses.

    passive maps object -> collision shape. A dynamic object with children collides as the
    compound of its children's convex hulls, otherwise as its own convex hull. After the run the rigid-body world is removed and the
    final transforms are written back as plain object transforms, so rendering never depends on
    the point cache or the current frame.
    """
    scene.render.fps = cfg.fps
    scene.render.fps_base = 1.0
    scene.frame_start = 1
    scene.frame_end = cfg.max_frames + 1
    world = compat.rigid_body_world_add(scene)
    world.substeps_per_frame = cfg.substeps_per_frame
    world.solver_iterations = cfg.solver_iterations
    world.use_split_impulse = True
    world.point_cache.frame_start = 1
    world.point_cache.frame_end = cfg.max_frames + 1
    for obj, shape in passive.items():
        _setup_body(world, obj, "PASSIVE", shape, cfg)
    for obj in dynamic:
        parts = list(obj.children)
        _setup_body(world, obj, "ACTIVE", "COMPOUND" if parts else "CONVEX_HULL", cfg, bodies[obj.name])
        for part in parts:  # Bullet's compound takes its friction from the children
            _setup_body(world, part, "ACTIVE", "CONVEX_HULL", cfg, bodies[obj.name], mass=False)

    scene.frame_set(1)
    previous = np.array([np.array(o.matrix_world) for o in dynamic])
    calm, frame, settled = 0, 1, False
    while frame <= cfg.max_frames:
        frame += 1
        scene.frame_set(frame)
        current = np.array([np.array(o.matrix_world) for o in dynamic])
        linear, angular = _speeds(previous, current, cfg.fps)
        previous = current
        calm = calm + 1 if (linear < cfg.settle_linear_speed and angular < cfg.settle_angular_speed) else 0
        if calm >= cfg.settle_frames:
            settled = True
            break

    final = {o.name: o.matrix_world.copy() for o in dynamic}
    compat.rigid_body_world_remove(scene)
    scene.frame_set(1)
    for obj in dynamic:
        obj.matrix_world = final[obj.name]
    return WaveReport(wave=wave, frames=frame - 1, settled=settled)
