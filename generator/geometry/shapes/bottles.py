"""A bottle: a revolved body, shoulder and neck; three superquadrics approximate it."""

from __future__ import annotations

import trimesh

from generator.geometry.shapes.construction import SPIN_Z, revolve, ring_keypoints, rings_skeleton

SYMMETRIES = SPIN_Z
skeleton = rings_skeleton(("base_center", "cap_top"))


def bottle(radius_m: float, height_m: float, neck_radius_m: float) -> trimesh.Trimesh:
    r, h, n = radius_m, height_m, min(neck_radius_m, 0.9 * radius_m)
    return revolve([
        (0.0, 0.0), (0.92 * r, 0.0), (r, 0.02 * h), (r, 0.62 * h),
        (0.75 * r, 0.74 * h), (n, 0.82 * h), (n, 0.97 * h), (1.1 * n, 0.975 * h), (1.1 * n, h), (0.0, h),
    ])


def keypoints(radius_m, height_m, neck_radius_m):
    return [("base_center", (0.0, 0.0, 0.0)), ("cap_top", (0.0, 0.0, height_m)),
            ("neck_base", (0.0, 0.0, 0.82 * height_m))] + ring_keypoints("shoulder", radius_m, 0.62 * height_m)


def superquadric_parts(radius_m, height_m, neck_radius_m):
    r, h, n = radius_m, height_m, min(neck_radius_m, 0.9 * radius_m)
    return [(0.1, 1.0, (r, r, 0.31 * h), (0.0, 0.0, 0.31 * h)),
            (0.4, 1.0, ((0.75 * r + n) / 2 + 0.1 * r, (0.75 * r + n) / 2 + 0.1 * r, 0.1 * h), (0.0, 0.0, 0.72 * h)),
            (0.1, 1.0, (1.05 * n, 1.05 * n, 0.09 * h), (0.0, 0.0, 0.91 * h))]
