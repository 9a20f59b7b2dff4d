"""A mug: a revolved cup with a handle swept along an arc. The handle breaks every rotation,
so it has no symmetries; it collides as wall sectors, a floor disk and two handle halves."""

from __future__ import annotations

import math

import numpy as np
import trimesh

from generator.geometry.shapes.construction import (CAVITY_SECTORS, disk, revolve, revolved_quads, ring_keypoints,
                                                    rings_skeleton, tube_along_arc)

SYMMETRIES: dict = {}
skeleton = rings_skeleton(("base_center", "rim_center"),
                          (("handle_top", "handle_outer"), ("handle_outer", "handle_bottom")))
HANDLE_SEGMENTS = 5  # superquadric pieces along the handle's arc


def _handle(r: float, h: float, w: float, start_deg: float = -75.0, stop_deg: float = 75.0, rings: int = 12):
    handle_r = 0.32 * h
    return tube_along_arc(
        center=(r - 0.25 * handle_r, 0.0, 0.5 * h), major_r=handle_r, minor_r=max(0.5 * w, 0.05 * handle_r) * 1.4,
        start=math.radians(start_deg), stop=math.radians(stop_deg), rings=rings,
    )


def mug(radius_m: float, height_m: float, wall_m: float) -> trimesh.Trimesh:
    r, h, w = radius_m, height_m, min(wall_m, 0.3 * radius_m)
    body = revolve([(0.0, 0.0), (r, 0.0), (r, h), (r - w, h), (r - w, w), (0.0, w)])
    return trimesh.util.concatenate([body, _handle(r, h, w)])


def collision_parts(radius_m: float, height_m: float, wall_m: float) -> list[np.ndarray]:
    r, h, w = radius_m, height_m, min(wall_m, 0.3 * radius_m)
    parts = revolved_quads([[(r - w, 0.0), (r, 0.0), (r, h), (r - w, h)]], CAVITY_SECTORS, angles=3)
    parts.append(disk(r - w, 0.0, w, 2 * CAVITY_SECTORS))
    # two halves of the handle: each hull spans the chord of its 75-degree arc, so the handle's
    # hole is a little smaller than drawn
    for start, stop in ((-75, 0), (0, 75)):
        parts.append(_handle(r, h, w, start, stop, rings=4).vertices)
    return parts


def keypoints(radius_m, height_m, wall_m):
    handle_r = 0.32 * height_m
    centre = np.array([radius_m - 0.25 * handle_r, 0.0, 0.5 * height_m])
    def on_handle(deg):
        a = math.radians(deg)
        return tuple(float(c) for c in centre + handle_r * np.array([math.cos(a), 0.0, math.sin(a)]))
    return [("base_center", (0.0, 0.0, 0.0)), ("rim_center", (0.0, 0.0, height_m))] + \
        ring_keypoints("rim", radius_m, height_m) + \
        [("handle_top", on_handle(75)), ("handle_outer", on_handle(0)), ("handle_bottom", on_handle(-75))]


def superquadric_parts(radius_m, height_m, wall_m):
    """The body, and the handle as short round-section pieces along its arc: one solid part would
    fill the handle's opening, which is not the mug."""
    handle_r = 0.32 * height_m
    minor = max(0.5 * min(wall_m, 0.3 * radius_m), 0.05 * handle_r) * 1.4
    centre = np.array([radius_m - 0.25 * handle_r, 0.0, 0.5 * height_m])  # the arc of _handle
    edges = np.radians(np.linspace(-75.0, 75.0, HANDLE_SEGMENTS + 1))
    half_span = (edges[1] - edges[0]) / 2
    # each piece is a chord of the arc, put halfway between chord and arc so it strays least from the tube
    mid_radius = handle_r * (1 + math.cos(half_span)) / 2
    parts = [(0.1, 1.0, (radius_m, radius_m, height_m / 2), (0.0, 0.0, height_m / 2))]
    for a in (edges[:-1] + edges[1:]) / 2:
        parts.append((0.3, 1.0, (0.9 * minor, 0.9 * minor, handle_r * math.sin(half_span)),
                      tuple(centre + mid_radius * np.array([math.cos(a), 0.0, math.sin(a)])),
                      ((0.0, 1.0, 0.0), -math.degrees(a))))  # local z along the arc's tangent
    return parts
