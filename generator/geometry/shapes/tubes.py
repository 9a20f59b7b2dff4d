"""A pipe section: a hollow cylinder about z; it collides as wall sectors."""

from __future__ import annotations

import numpy as np
import trimesh

from generator.geometry.shapes.construction import (SECTIONS, SPIN_Z_AND_FLIP, revolved_quads, ring_keypoints,
                                                    ring_segments_sq, rings_skeleton)

SYMMETRIES = SPIN_Z_AND_FLIP
skeleton = rings_skeleton(("top_center", "bottom_center"))


def tube(radius_m: float, height_m: float, wall_m: float) -> trimesh.Trimesh:
    """A pipe section: a hollow cylinder about z."""
    return trimesh.creation.annulus(r_min=radius_m - min(wall_m, 0.5 * radius_m), r_max=radius_m, height=height_m,
                                    sections=SECTIONS)


def collision_parts(radius_m: float, height_m: float, wall_m: float) -> list[np.ndarray]:
    inner = radius_m - min(wall_m, 0.5 * radius_m)
    h = height_m / 2
    return revolved_quads([[(inner, -h), (radius_m, -h), (radius_m, h), (inner, h)]])


def keypoints(radius_m, height_m, wall_m):
    h = height_m / 2
    return [("top_center", (0.0, 0.0, h)), ("bottom_center", (0.0, 0.0, -h))] + \
        ring_keypoints("top_rim", radius_m, h) + ring_keypoints("bottom_rim", radius_m, -h)


def superquadric_parts(radius_m, height_m, wall_m):
    w = min(wall_m, 0.5 * radius_m)
    return ring_segments_sq(radius_m - w / 2, w / 2, height_m / 2, 0.1, 0.1)
