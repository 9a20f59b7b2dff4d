"""Grasp candidates of one object mesh in its object frame, sampled with a generator seeded by
the mesh content (mesh classes also cached on disk by it, like the convex decompositions; the
caller's ``Library`` memoises them in memory)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np
import trimesh

from generator.geometry import meshes
from generator.grasps import models

MODEL_VERSION = 1  # part of the cache key: bump when sampling or the models change
CLOUD_SAMPLES = 2000  # surface points where the jaw's contacts are looked for
CONTACT_PATCH_M = 0.001  # a finger pad's contact: the surface within this of its plane
DIGITS = 9  # candidates are rounded once, so cached and fresh ones are the same numbers


@dataclass(frozen=True)
class SamplingSettings:
    """What the candidates depend on (a subset of GraspsConfig)."""

    suction_candidates: int
    suction_radius_m: float
    suction_seal_tolerance_m: float
    suction_rim_points: int
    jaw_pairs: int
    jaw_approaches: int
    jaw_friction: float
    jaw_min_opening_m: float
    jaw_max_opening_m: float
    jaw_clearance_m: float
    jaw_finger_width_m: float
    jaw_finger_thickness_m: float
    jaw_finger_length_m: float
    jaw_depth_m: float

    @classmethod
    def from_config(cls, cfg) -> "SamplingSettings":
        return cls(**{name: getattr(cfg, name) for name in cls.__dataclass_fields__})


@dataclass(frozen=True)
class ObjectGrasps:
    """Object-frame candidates that pass their geometric model (read-only arrays)."""

    suction_points: np.ndarray  # (S, 3) contacts
    suction_normals: np.ndarray  # (S, 3) outward normals; the cup approaches along -normal
    suction_deviation: np.ndarray  # (S,) rim deviation in metres (<= the seal tolerance)
    jaw_centres: np.ndarray  # (J, 3) midpoint of the contacts
    jaw_rotations: np.ndarray  # (J, 3, 3) columns: approach, closing axis, approach x closing
    jaw_contacts: np.ndarray  # (J, 2, 3)
    jaw_widths: np.ndarray  # (J,) contact distance
    jaw_min_friction: np.ndarray  # (J,)

    def to_dict(self) -> dict:
        return {name: np.round(getattr(self, name), DIGITS).tolist() for name in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, data: dict) -> "ObjectGrasps":
        shapes = {"suction_points": (-1, 3), "suction_normals": (-1, 3), "suction_deviation": (-1,),
                  "jaw_centres": (-1, 3), "jaw_rotations": (-1, 3, 3), "jaw_contacts": (-1, 2, 3),
                  "jaw_widths": (-1,), "jaw_min_friction": (-1,)}
        arrays = {}
        for name, shape in shapes.items():
            array = np.asarray(data[name], float).reshape(shape)
            array.setflags(write=False)
            arrays[name] = array
        return cls(**arrays)


def _surface_samples(mesh: trimesh.Trimesh, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform points with their face normals."""
    areas = mesh.area_faces
    faces = rng.choice(len(areas), size=count, p=areas / areas.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    corners = mesh.triangles[faces]
    points = corners[:, 0] + u[:, None] * (corners[:, 1] - corners[:, 0]) + v[:, None] * (corners[:, 2] - corners[:, 0])
    return points, mesh.face_normals[faces]


def _suction(mesh: trimesh.Trimesh, s: SamplingSettings, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    points, normals = _surface_samples(mesh, s.suction_candidates, rng)
    deviation = models.rim_deviation(mesh, points, normals, s.suction_radius_m, s.suction_rim_points)
    sealed = deviation <= s.suction_seal_tolerance_m
    return points[sealed], normals[sealed], deviation[sealed]


def _first_solid(mesh: trimesh.Trimesh, points: np.ndarray, directions: np.ndarray):
    """Where the line through each point along its direction first enters the mesh and leaves
    it again (a wall of a bowl, the whole of a convex object); rows without such a segment are
    dropped. Returns (rows, entry, exit)."""
    reach = 2.0 * float(np.linalg.norm(mesh.extents))
    origins = points - reach * directions
    t, faces = models.ray_first_hits(mesh.triangles, origins, directions)
    rows = np.flatnonzero((faces[:, 1] >= 0) & (t[:, 1] - t[:, 0] > 1e-6))
    at = origins[rows, None] + t[rows, :, None] * directions[rows, None]
    return rows, at[:, 0], at[:, 1]


def _jaw(mesh: trimesh.Trimesh, s: SamplingSettings, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Closing axes from antipodal lines through the object (their first solid segment), then for
    each approach the jaw placed with its fingertips jaw_depth_m past the object's nearest point
    under the open jaw, and closed: the fingers stop at the smallest and largest closing
    coordinate of the surface inside their sweep (their length along the approach, their width
    across, the opening), so the pair is scored where the fingers touch. The gripper origin is
    the middle between the finger pads."""
    points, normals = _surface_samples(mesh, s.jaw_pairs, rng)
    # Closing axes inside the friction cone around the inward normal (antipodal sampling), half
    # of them along the normal itself: on flat faces only those meet the opposite face squarely.
    t1, t2 = models.tangent_basis(normals)
    tilt = np.where(rng.random(len(points)) < 0.5, 0.0, np.arctan(s.jaw_friction * np.sqrt(rng.random(len(points)))))
    turn = 2 * np.pi * rng.random(len(points))
    axes = (-normals * np.cos(tilt)[:, None]
            + np.sin(tilt)[:, None] * (np.cos(turn)[:, None] * t1 + np.sin(turn)[:, None] * t2))
    rows, c1, c2 = _first_solid(mesh, points, axes)
    closing = axes[rows]
    u, v = models.tangent_basis(closing)
    phase = 2 * np.pi * rng.random(len(closing))
    angles = (phase[:, None] + 2 * np.pi * np.arange(s.jaw_approaches)[None, :] / s.jaw_approaches).ravel()
    closing = np.repeat(closing, s.jaw_approaches, axis=0)
    approach = np.cos(angles)[:, None] * np.repeat(u, s.jaw_approaches, axis=0) + \
        np.sin(angles)[:, None] * np.repeat(v, s.jaw_approaches, axis=0)
    third = np.cross(approach, closing)
    start = np.repeat((c1 + c2) / 2, s.jaw_approaches, axis=0)
    cloud, cloud_normals = _surface_samples(mesh, CLOUD_SAMPLES, rng)
    # (G, P) coordinates of every cloud point in every grasp's frame, by matrix products
    x, y, z = ((cloud @ axis.T).T - np.sum(start * axis, axis=1)[:, None] for axis in (approach, closing, third))
    across = np.abs(z) <= s.jaw_finger_width_m / 2
    under_jaw = across & (np.abs(y) <= s.jaw_max_opening_m / 2 + s.jaw_finger_thickness_m)
    top = np.where(under_jaw, x, np.inf).min(axis=1)  # the nearest point to the palm
    depth = np.where(np.isfinite(top), top, 0.0) + s.jaw_depth_m - s.jaw_finger_length_m / 2  # the origin's
    sweep = across & (np.abs(x - depth[:, None]) <= s.jaw_finger_length_m / 2)
    window = s.jaw_max_opening_m / 2 - s.jaw_clearance_m  # the widest the open jaw takes in
    inside = sweep & (np.abs(y) <= window)
    touched = inside.any(axis=1)  # the others get width 0 and are dropped
    y_lo = np.where(touched, np.where(inside, y, np.inf).min(axis=1), 0.0)
    y_hi = np.where(touched, np.where(inside, y, -np.inf).max(axis=1), 0.0)
    # A finger pad touches the patch within CONTACT_PATCH_M of its plane; the best-aligned normal
    # there decides (a single sample on a rounded rim would be tilted by where it happens to lie).
    facing = cloud_normals @ closing.T  # (P, G): n . d
    lo = np.where(inside & (y <= y_lo[:, None] + CONTACT_PATCH_M), -facing.T, -np.inf).argmax(axis=1)
    hi = np.where(inside & (y >= y_hi[:, None] - CONTACT_PATCH_M), facing.T, -np.inf).argmax(axis=1)
    width = y_hi - y_lo
    # material right beyond a contact, where a finger and its clearance would be: it cannot close there
    finger = s.jaw_clearance_m + s.jaw_finger_thickness_m
    blocked = (sweep & (((y > y_hi[:, None]) & (y <= y_hi[:, None] + finger))
                        | ((y < y_lo[:, None]) & (y >= y_lo[:, None] - finger)))).any(axis=1)
    mu = models.antipodal_min_friction(closing, cloud_normals[lo], cloud_normals[hi])
    keep = (touched & ~blocked & (width > 0) & (mu <= s.jaw_friction) & (width >= s.jaw_min_opening_m)
            & (width + 2 * s.jaw_clearance_m <= s.jaw_max_opening_m))
    centres = start + approach * depth[:, None] + closing * ((y_hi + y_lo) / 2)[:, None]
    rotations = np.stack([approach, closing, third], axis=-1)
    contacts = np.stack([cloud[lo], cloud[hi]], axis=1)
    return centres[keep], rotations[keep], contacts[keep], width[keep], mu[keep]


def sample_grasps(mesh: trimesh.Trimesh, settings: SamplingSettings, seed: int) -> ObjectGrasps:
    rng = np.random.default_rng(seed)
    suction = _suction(mesh, settings, rng)
    jaw = _jaw(mesh, settings, rng)
    raw = dict(zip(ObjectGrasps.__dataclass_fields__, (*suction, *jaw)))
    return ObjectGrasps.from_dict({k: np.round(np.asarray(v, float), DIGITS).tolist() for k, v in raw.items()})


def _key(digest: str, settings: SamplingSettings) -> str:
    text = json.dumps({"mesh": digest, "settings": settings.__dict__, "version": MODEL_VERSION}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def object_grasps(mesh: trimesh.Trimesh, settings: SamplingSettings, on_disk: bool) -> ObjectGrasps:
    """The candidates of a mesh (object frame), a function of its content and the settings;
    ``on_disk``: read from and kept in the user cache (mesh classes, whose meshes recur across scenes)."""
    key = _key(meshes.mesh_digest(mesh), settings)
    found = meshes.cached_json("grasps", key) if on_disk else None
    if found is not None:
        return ObjectGrasps.from_dict(found)
    grasps = sample_grasps(mesh, settings, int(key[:15], 16))
    if on_disk:
        meshes.store_json("grasps", key, grasps.to_dict())
    return grasps
