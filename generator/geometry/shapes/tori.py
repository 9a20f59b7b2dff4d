"""A ring (a rubber seal, a washer-like part) about z; it collides as tube sectors."""

from __future__ import annotations

import math

import numpy as np
import trimesh

from generator.geometry.shapes.construction import (COLLISION_SECTORS, SECTIONS, SPIN_Z_AND_FLIP, ring_keypoints,
                                                    ring_segments_sq, rings_skeleton)

SYMMETRIES = SPIN_Z_AND_FLIP
skeleton = rings_skeleton()


def torus(major_radius_m: float, minor_radius_m: float) -> trimesh.Trimesh:
    """A ring (a rubber seal or a washer-like part) about z."""
    return trimesh.creation.torus(major_radius=major_radius_m, minor_radius=min(minor_radius_m, 0.8 * major_radius_m),
                                  major_sections=SECTIONS, minor_sections=16)


def collision_parts(major_radius_m: float, minor_radius_m: float) -> list[np.ndarray]:
    """Per sector, the tube's circular cross-sections at both ends (their hull hugs the surface)."""
    r = min(minor_radius_m, 0.8 * major_radius_m)
    circle = np.linspace(0.0, 2 * math.pi, 16, endpoint=False)
    edges = np.linspace(0.0, 2 * math.pi, COLLISION_SECTORS + 1)
    parts = []
    for a0, a1 in zip(edges[:-1], edges[1:]):
        parts.append(np.array([((major_radius_m + r * math.cos(b)) * math.cos(a), (major_radius_m + r * math.cos(b)) * math.sin(a),
                                r * math.sin(b)) for a in (a0, a1) for b in circle]))
    return parts


def keypoints(major_radius_m, minor_radius_m):
    r = min(minor_radius_m, 0.8 * major_radius_m)
    return ring_keypoints("outer", major_radius_m + r, 0.0) + ring_keypoints("inner", major_radius_m - r, 0.0)


def superquadric_parts(major_radius_m, minor_radius_m):
    r = min(minor_radius_m, 0.8 * major_radius_m)
    return ring_segments_sq(major_radius_m, r, r, 1.0, 1.0)
