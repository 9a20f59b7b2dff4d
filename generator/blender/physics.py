"""Rigid-body drop: Bullet through Blender's rigid-body world, run until everything is calm."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Callable

import bpy
import numpy as np
import trimesh

from generator.blender import compat
from generator.config import PhysicsConfig

# Bullet's convex-hull support function is linear in the hull's points: a 642-point fruit cost
# 15x a box per frame (bench/RESULTS.md). Hulls with more points collide as a reduced hull.
MAX_HULL_POINTS = 48
HULL_PROXY_SUFFIX = "_collision_hull"
SHEET_PATCH_SUFFIX = "_collision_patch"
SHEET_PATCH_M = 0.05
SHEET_PATCH_THICKNESS_M = 0.001
GRAVITY = 9.81


@dataclass(frozen=True)
class BodyParams:
    mass_kg: float
    friction: float | None  # None: the config's


@dataclass
class WaveReport:
    wave: int
    frames: int
    settled: bool
    substeps: int  # the most substeps any frame took


def _speeds(prev: np.ndarray, cur: np.ndarray, fps: int) -> tuple[np.ndarray, np.ndarray]:
    """Per object, linear (m/s) and angular (rad/s) speed between two frames."""
    linear = np.linalg.norm(cur[:, :3, 3] - prev[:, :3, 3], axis=1) * fps
    return linear, rotation_angles(prev[:, :3, :3], cur[:, :3, :3]) * fps


def rotation_angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad) of each rotation from a[..., :, :] to b[..., :, :]."""
    relative = np.einsum("...ji,...jk->...ik", a, b)
    return np.arccos(np.clip((np.trace(relative, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0))


def _calm(window: np.ndarray, cfg: PhysicsConfig) -> np.ndarray:
    """Which bodies stayed calm over ``window`` ((frames, n, 4, 4) poses, the first the oldest):
    none strayed further from its pose at the window's start than it would have moving at the
    calm speeds for the whole window. A resting body's in-place jitter (Bullet's contacts chatter
    by a few tenths of a millimetre and degree per frame, faster than the calm speeds frame to frame)
    is calm; a body that drifts, rolls or bounces is not."""
    seconds = (len(window) - 1) / cfg.fps
    drift = np.linalg.norm(window[:, :, :3, 3] - window[0, :, :3, 3], axis=2).max(axis=0)
    turn = rotation_angles(window[0, :, :3, :3], window[:, :, :3, :3]).max(axis=0)
    return (drift < cfg.settle_linear_speed * seconds) & (turn < cfg.settle_angular_speed * seconds)


def reduced_hull(points: np.ndarray, limit: int = MAX_HULL_POINTS) -> trimesh.Trimesh | None:
    """The convex hull of ``limit`` of the hull's points spread by farthest-point sampling, or
    None when the hull has no more points than that. Deterministic: it starts at the hull
    point farthest from the centroid (lowest index on ties)."""
    hull = trimesh.convex.convex_hull(points)
    vertices = np.asarray(hull.vertices)
    if len(vertices) <= limit:
        return None
    chosen = [int(np.argmax(np.linalg.norm(vertices - vertices.mean(axis=0), axis=1)))]
    distance = np.linalg.norm(vertices - vertices[chosen[0]], axis=1)
    while len(chosen) < limit:
        chosen.append(int(np.argmax(distance)))
        distance = np.minimum(distance, np.linalg.norm(vertices - vertices[chosen[-1]], axis=1))
    return trimesh.convex.convex_hull(vertices[chosen])


def add_hull_proxy(obj):
    """Give a convex body (no collision parts) with a many-point hull a hidden child holding its
    reduced hull, so it collides as that one-part compound. The child's points lie on the
    object's surface, so contacts stay within the hull's sag (about 1 mm on a 4 cm fruit).
    Returns the child, or None when the body needs none."""
    if list(obj.children):
        return None
    mesh = obj.data
    local = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", local)
    hull = reduced_hull(local.reshape(-1, 3), MAX_HULL_POINTS)  # read at call time: the bench turns it off
    return None if hull is None else _hull_child(obj, obj.name + HULL_PROXY_SUFFIX, hull.vertices, hull.faces)


def _hull_child(obj, name: str, vertices: np.ndarray, faces: np.ndarray | None = None):
    """A hidden child of ``obj`` whose mesh holds ``vertices`` (in ``obj``'s frame; ``faces`` only to
    show it), one convex part of ``obj``'s compound: Bullet's convex hull shape is made of the points."""
    data = bpy.data.meshes.new(name)
    data.from_pydata(np.asarray(vertices).tolist(), [], [] if faces is None else np.asarray(faces).tolist())
    child = bpy.data.objects.new(name, data)
    obj.users_collection[0].objects.link(child)
    child.parent = obj  # at identity parent inverse: the child's vertices are in the object's frame
    child.hide_render = True
    child.display_type = "WIRE"
    return child


def sheet_patches(rest: np.ndarray, shape: np.ndarray, faces: np.ndarray) -> list[np.ndarray]:
    """Point sets whose convex hulls together cover a settled sheet: its rest mesh (``rest``, (V, 3))
    cut into cells of about SHEET_PATCH_M across its two longest extents, each cell's faces (by their
    rest centroids) taken at their settled positions (``shape``, (V, 3), the rest order). A cell holds
    both film layers of a bag where they lie, so its hull is solid; cells share the vertices on their
    borders, so the hulls leave no gaps. Each set is doubled SHEET_PATCH_THICKNESS_M apart across its
    thinnest direction: a flat patch has no volume of its own."""
    extent = rest.max(axis=0) - rest.min(axis=0)
    axes = np.argsort(extent)[::-1][:2]
    centroids = rest[faces].mean(axis=1)[:, axes]
    counts = np.maximum(1, np.round(extent[axes] / SHEET_PATCH_M)).astype(int)
    cell = np.minimum((centroids - rest.min(axis=0)[axes]) / extent[axes] * counts, counts - 1).astype(int)
    keys = cell[:, 0] * counts[1] + cell[:, 1]
    patches = []
    for key in np.unique(keys):
        points = shape[np.unique(faces[keys == key])]
        thinnest = np.linalg.svd(points - points.mean(axis=0), full_matrices=False)[2][-1]
        offset = thinnest * SHEET_PATCH_THICKNESS_M / 2
        patches.append(np.vstack([points + offset, points - offset]))
    return patches


def add_sheet_patches(obj, rest: trimesh.Trimesh, shape: np.ndarray) -> list:
    """Give a frozen sheet (at an identity transform; ``shape`` its settled (V, 3) world vertices in
    the vertex order of its rest mesh ``rest``) hidden children holding ``sheet_patches``, so Bullet
    meets it as a compound of convex pieces. As one triangle mesh, six settled sheets made each
    frame of the rigid wave dropped on them 6-7x dearer (5.0.1, bench/bench_deformables.py).
    Returns the children."""
    pieces = sheet_patches(np.asarray(rest.vertices), shape, np.asarray(rest.faces))
    return [_hull_child(obj, f"{obj.name}{SHEET_PATCH_SUFFIX}_{k:03d}", points) for k, points in enumerate(pieces)]


def substeps_for(cfg: PhysicsConfig, thinnest_m: float, speed_m_s: float) -> int:
    """Substeps per frame so that a point moving at ``speed_m_s`` moves at most twice the thinnest
    collision piece per substep: to pass through another body in one step, a piece must move
    further than both pieces' widths together, and what a falling body meets in a pile is at rest
    or slower than itself. Never fewer than the config's."""
    needed = math.ceil(speed_m_s / (cfg.fps * 2 * max(thinnest_m, 1e-4)))
    return int(min(max(cfg.substeps_per_frame, needed), 100))


def _radius(obj) -> float:
    """Farthest vertex from the object's origin (its centre of mass): turning at w rad/s, no point
    of it moves faster than w times this."""
    local = np.empty(len(obj.data.vertices) * 3)
    obj.data.vertices.foreach_get("co", local)
    return float(np.linalg.norm(local.reshape(-1, 3), axis=1).max())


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
    if cfg.deactivation:  # set on passive bodies too: a frozen body may move again in a later run
        # Bullet puts a body to sleep once it has stayed below these speeds for 2 s (its
        # deactivation time): the calm thresholds, so a sleeping body is a calm one that no
        # longer jitters or costs solver time.
        body.use_deactivation = True
        body.deactivate_linear_velocity = cfg.settle_linear_speed
        body.deactivate_angular_velocity = cfg.settle_angular_speed


def _setup_shape(world, obj, body_type: str, shape: str, cfg: PhysicsConfig, params: BodyParams | None = None) -> None:
    """``obj`` as a body of ``shape``; a COMPOUND's parts are its children, each its convex hull."""
    _setup_body(world, obj, body_type, shape, cfg, params)
    if shape == "COMPOUND":
        for part in obj.children:  # Bullet's compound takes its friction from the children
            _setup_body(world, part, body_type, "CONVEX_HULL", cfg, params, mass=False)


def _add_object(world, obj, body_type: str, cfg: PhysicsConfig, params: BodyParams) -> None:
    """A dropped object: the compound of its children's convex hulls if it has children, else its hull."""
    _setup_shape(world, obj, body_type, "COMPOUND" if obj.children else "CONVEX_HULL", cfg, params)


# Once a wave has landed and all but a few of its bodies have come to rest, the rest holds up the
# settle while each frame still solves every contact of the pile (the pile is one Bullet island,
# which sleeps only when all of it has been calm for 2 s). The drop then goes on in a new run in
# which the calm bodies away from the movers are passive colliders (as settled waves are).
TAIL_AFTER_FRAMES = 30
TAIL_CHECK_FRAMES = 10
TAIL_MOVING_SHARE = 0.25
TAIL_KEEP_SHARE = 0.9
NEIGHBOUR_GAP_M = 0.01


def simulate_wave(world: "DropWorld", dynamic: list, frozen: list, wave: int, thinnest_m: float,
                  gone: Callable[[np.ndarray], np.ndarray]) -> WaveReport:
    """Drop ``dynamic`` objects from their current poses onto ``frozen`` objects (settled lower
    waves, passive colliders now) and the world's passive colliders; leave them at rest, their
    poses plain object transforms.

    The wave is settled when every dynamic body has stayed calm (``_calm``) over the last
    ``settle_frames`` frames, within ``max_frames``; bodies for which ``gone`` (an (n, 3) array
    of positions -> bool mask) is true have left the bin and are not waited for (one rolling
    over the table would otherwise hold up the pile). Each frame's substeps are sized to the
    fastest surface point of the frame before (``substeps_for``, ``thinnest_m``): many while the
    wave falls, the config's once it has landed. When at most TAIL_MOVING_SHARE of the bodies
    still move, the calm ones that touch no mover and rest on none are frozen (``_movers_and_load``)
    and the movers go on from rest with their neighbours.
    """
    cfg = world.cfg
    frames, most, moving = 0, cfg.substeps_per_frame, list(dynamic)
    while True:
        run, settled, substeps, keep = _run(world, moving, frozen, thinnest_m, gone, cfg.max_frames - frames)
        frames, most = frames + run, max(most, substeps)
        if settled or keep is None or frames >= cfg.max_frames:
            return WaveReport(wave=wave, frames=frames, settled=settled, substeps=most)
        frozen = frozen + [o for o, k in zip(moving, keep) if not k]
        moving = [o for o, k in zip(moving, keep) if k]


def _world_boxes(objects: list) -> np.ndarray:
    """(n, 2, 3) world-space bounding boxes of the objects' meshes."""
    boxes = []
    for obj in objects:
        local = np.empty(len(obj.data.vertices) * 3)
        obj.data.vertices.foreach_get("co", local)
        m = np.array(obj.matrix_world)
        world = local.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
        boxes.append((world.min(axis=0), world.max(axis=0)))
    return np.array(boxes)


def _movers_and_load(objects: list, still: np.ndarray) -> np.ndarray:
    """Which bodies stay dynamic: those not ``still``, the ones whose bounding boxes come within
    NEIGHBOUR_GAP_M of them, and, repeatedly, every body resting on one already kept (touching it,
    its centre higher), so nothing is frozen on top of something that still moves."""
    boxes = _world_boxes(objects)
    near = ((boxes[:, None, 0] < boxes[None, :, 1] + NEIGHBOUR_GAP_M)
            & (boxes[None, :, 0] < boxes[:, None, 1] + NEIGHBOUR_GAP_M)).all(axis=2)
    keep = ~still
    keep = keep | near[keep].any(axis=0)
    heights = boxes.mean(axis=1)[:, 2]
    above = heights[:, None] > heights[None, :]  # [i, j]: i's centre is above j's
    while True:
        grown = keep | (near & above & keep[None]).any(axis=1)
        if (grown == keep).all():
            return keep
        keep = grown


def _configure_world(scene, world, cfg: PhysicsConfig, frames: int) -> None:
    scene.render.fps = cfg.fps
    scene.render.fps_base = 1.0
    scene.frame_start = 1
    scene.frame_end = frames + 1
    world.substeps_per_frame = cfg.substeps_per_frame
    world.solver_iterations = cfg.solver_iterations
    world.use_split_impulse = True
    world.point_cache.frame_start = 1
    world.point_cache.frame_end = frames + 1


class DropWorld:
    """One rigid-body world for the runs of a drop (its waves and their tails). Adding and removing
    a world costs about half a second with a hundred bodies (Blender re-evaluates the whole
    scene each time); a run in the same world only changes its bodies' types and restarts the
    simulation from the current poses, for which Blender rebuilds the Bullet world itself.
    ``close`` removes it and leaves every body's pose a plain object transform."""

    def __init__(self, scene, bodies: dict, passive: dict, cfg: PhysicsConfig):
        self.scene, self.bodies, self.passive, self.cfg = scene, bodies, passive, cfg
        self.world = None
        self.types: dict = {}  # object -> its body type in the world

    def start(self, dynamic: list, frozen: list):
        """Make ``dynamic`` active and ``frozen`` passive bodies and restart the simulation at frame
        1 from the current poses; returns the Blender world."""
        if self.world is None:
            self.world = compat.rigid_body_world_add(self.scene)
            for obj, shape in self.passive.items():
                _setup_shape(self.world, obj, "PASSIVE", shape, self.cfg)
        for objects, body_type in ((frozen, "PASSIVE"), (dynamic, "ACTIVE")):
            for obj in objects:
                if obj not in self.types:
                    _add_object(self.world, obj, body_type, self.cfg, self.bodies[obj.name])
                elif self.types[obj] != body_type:
                    for piece in [obj, *obj.children]:
                        piece.rigid_body.type = body_type
                self.types[obj] = body_type
        # Setting the world's settings also marks its point cache outdated, so the next run is
        # simulated from the current poses and not read from the last run's cache.
        _configure_world(self.scene, self.world, self.cfg, self.cfg.max_frames)
        self.scene.frame_set(1)
        return self.world

    def rest(self, objects: list) -> None:
        """Back at frame 1, with ``objects`` left where the run moved them."""
        final = [o.matrix_world.copy() for o in objects]
        self.scene.frame_set(1)
        for obj, matrix in zip(objects, final):
            obj.matrix_world = matrix

    def forget(self, obj) -> None:
        """``obj`` is about to be deleted: close the world first if it holds it (a world must not
        hold a deleted object); the next run opens a new one."""
        if obj in self.types:
            self.close()

    def close(self) -> None:
        if self.world is None:
            return
        self.rest(list(self.types))
        compat.rigid_body_world_remove(self.scene)
        self.scene.frame_set(1)
        self.world, self.types = None, {}


def _run(drop_world: DropWorld, dynamic: list, frozen: list, thinnest_m: float,
         gone: Callable[[np.ndarray], np.ndarray], frame_limit: int) -> tuple[int, bool, int, np.ndarray | None]:
    """One run of the drop world from the current poses: (frames run, settled, most substeps, and
    when it stopped for the tail, which bodies are to go on moving, else None)."""
    scene, cfg = drop_world.scene, drop_world.cfg
    world = drop_world.start(dynamic, frozen)
    radii = np.array([_radius(o) for o in dynamic])
    # A speed measured over the frame before is its middle's: by the end of the next frame gravity
    # can have added 1.5 frames' worth (and an impact passes on no more than the impactor's speed).
    gained = 2 * GRAVITY / cfg.fps
    previous = np.array([np.array(o.matrix_world) for o in dynamic])
    frame, settled, most, fastest, tail = 1, False, cfg.substeps_per_frame, 0.0, None
    window = deque([previous], maxlen=cfg.settle_frames + 1)  # the poses of the last settle_frames frames
    while frame <= frame_limit:
        substeps = substeps_for(cfg, thinnest_m, fastest + gained)
        if substeps != world.substeps_per_frame:
            world.substeps_per_frame = substeps
        most = max(most, substeps)
        frame += 1
        scene.frame_set(frame)
        current = np.array([np.array(o.matrix_world) for o in dynamic])
        watched = ~gone(current[:, :3, 3])
        linear, angular = _speeds(previous, current, cfg.fps)
        previous = current
        fastest = float((linear + angular * radii)[watched].max()) if watched.any() else 0.0
        window.append(current)
        full = len(window) == window.maxlen
        still = (_calm(np.array(window), cfg) if full else np.zeros(len(dynamic), bool)) | ~watched
        if still.all():
            settled = True
            break
        if (frame > TAIL_AFTER_FRAMES and frame % TAIL_CHECK_FRAMES == 0
                and (~still).sum() <= TAIL_MOVING_SHARE * len(dynamic)):
            keep = _movers_and_load(dynamic, still)
            if keep.sum() <= TAIL_KEEP_SHARE * len(dynamic):  # else a new run would not pay for itself
                tail = keep
                break
    drop_world.rest(dynamic)
    return frame - 1, settled, most, tail
