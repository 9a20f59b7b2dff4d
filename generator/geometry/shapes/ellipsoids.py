"""A three-axis ellipsoid (a fruit, a ball): one exact superquadric, half turns about each axis."""

from __future__ import annotations

import trimesh

from generator.geometry.shapes.construction import HALF_TURNS_XYZ, RING_EDGES, rings_skeleton

SYMMETRIES = HALF_TURNS_XYZ
skeleton = rings_skeleton(("top", "bottom"), tuple(RING_EDGES))


def ellipsoid(radius_x_m: float, radius_y_m: float, radius_z_m: float) -> trimesh.Trimesh:
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    sphere.apply_scale((radius_x_m, radius_y_m, radius_z_m))
    return sphere


def keypoints(radius_x_m, radius_y_m, radius_z_m):
    return [("top", (0.0, 0.0, radius_z_m)), ("bottom", (0.0, 0.0, -radius_z_m)),
            ("+x", (radius_x_m, 0.0, 0.0)), ("+y", (0.0, radius_y_m, 0.0)),
            ("-x", (-radius_x_m, 0.0, 0.0)), ("-y", (0.0, -radius_y_m, 0.0))]


def superquadric_parts(radius_x_m, radius_y_m, radius_z_m):
    return [(1.0, 1.0, (radius_x_m, radius_y_m, radius_z_m), (0.0, 0.0, 0.0))]
