"""An open bowl: a quarter-ellipse wall on a foot ring; it collides as wall sectors and a floor disk."""

from __future__ import annotations

import math

import numpy as np
import trimesh

from generator.geometry.shapes.construction import (CAVITY_SECTORS, SPIN_Z, disk, revolve, revolved_quads,
                                                    ring_keypoints, rings_skeleton)

SYMMETRIES = SPIN_Z
skeleton = rings_skeleton(("base_center", "inner_bottom"))


def _profile(r: float, h: float, w: float) -> tuple[list, list]:
    """Outer and inner (radius, z) wall curves of a bowl, from the foot up to the rim."""
    angles = np.linspace(0.0, math.pi / 2, 9)
    foot = 0.45 * r
    outer = [(foot + (r - foot) * math.sin(a), h * (1 - math.cos(a))) for a in angles]
    inner = [(max(foot + (r - foot) * math.sin(a) - w, 0.0), w + (h - w) * (1 - math.cos(a))) for a in angles]
    return outer, inner


def bowl(radius_m: float, height_m: float, wall_m: float) -> trimesh.Trimesh:
    """An open bowl: a quarter-ellipse outer wall on a foot ring, offset inwards by the wall."""
    outer, inner = _profile(radius_m, height_m, min(wall_m, 0.3 * height_m))
    return revolve([(0.0, 0.0)] + outer + inner[::-1] + [(0.0, min(wall_m, 0.3 * height_m))])


def collision_parts(radius_m: float, height_m: float, wall_m: float) -> list[np.ndarray]:
    w = min(wall_m, 0.3 * height_m)
    outer, inner = _profile(radius_m, height_m, w)
    quads = [outer[a:b + 1] + inner[a:b + 1][::-1] for a, b in ((0, 4), (4, 8))]
    return revolved_quads(quads, CAVITY_SECTORS, angles=3) + [disk(0.45 * radius_m, 0.0, w, 2 * CAVITY_SECTORS)]


def keypoints(radius_m, height_m, wall_m):
    return [("base_center", (0.0, 0.0, 0.0)), ("inner_bottom", (0.0, 0.0, min(wall_m, 0.3 * height_m)))] + \
        ring_keypoints("rim", radius_m, height_m)


def superquadric_parts(radius_m, height_m, wall_m):
    return [(0.5, 1.0, (0.85 * radius_m, 0.85 * radius_m, height_m / 2), (0.0, 0.0, height_m / 2))]
