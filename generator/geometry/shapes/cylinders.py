"""A cylinder about z (a can, a tin): one exact superquadric, any spin about z and a flip."""

from __future__ import annotations

import trimesh

from generator.geometry.shapes.construction import SECTIONS, SPIN_Z_AND_FLIP, ring_keypoints, rings_skeleton

SYMMETRIES = SPIN_Z_AND_FLIP
skeleton = rings_skeleton(("top_center", "bottom_center"))


def cylinder(radius_m: float, height_m: float) -> trimesh.Trimesh:
    return trimesh.creation.cylinder(radius=radius_m, height=height_m, sections=SECTIONS)


def keypoints(radius_m, height_m):
    h = height_m / 2
    return [("top_center", (0.0, 0.0, h)), ("bottom_center", (0.0, 0.0, -h))] + \
        ring_keypoints("top_rim", radius_m, h) + ring_keypoints("bottom_rim", radius_m, -h)


def superquadric_parts(radius_m, height_m):
    return [(0.1, 1.0, (radius_m, radius_m, height_m / 2), (0.0, 0.0, 0.0))]
