"""Procedural meshes (pure numpy/trimesh): object shapes and the bin.

Every builder returns a ``trimesh.Trimesh`` in metres with its real size; object meshes are
re-centred so the origin is the centre of mass (what the rigid-body solver needs).
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field
from functools import lru_cache
from types import MappingProxyType
from typing import Callable, Mapping

import numpy as np
import trimesh

SECTIONS = 32


def _revolve(profile_rz: list[tuple[float, float]]) -> trimesh.Trimesh:
    """Revolve a (radius, z) polyline that starts and ends on the axis about +Z."""
    return trimesh.creation.revolve(np.asarray(profile_rz, dtype=float), sections=SECTIONS)


def capped_ring_mesh(rings: np.ndarray, bottom_cap: np.ndarray, top_cap: np.ndarray) -> trimesh.Trimesh:
    """A closed mesh from (R, M, 3) corresponding point rings: quads between consecutive rings,
    a fan from ``bottom_cap`` to the first ring and from ``top_cap`` to the last; normals outwards."""
    count, per_ring = rings.shape[:2]
    faces = []
    for ring in range(count - 1):
        for j in range(per_ring):
            a0, a1 = ring * per_ring + j, ring * per_ring + (j + 1) % per_ring
            faces += [(a0, a1, a1 + per_ring), (a0, a1 + per_ring, a0 + per_ring)]
    bottom, top, last = count * per_ring, count * per_ring + 1, (count - 1) * per_ring
    for j in range(per_ring):
        faces.append((bottom, (j + 1) % per_ring, j))
        faces.append((top, last + j, last + (j + 1) % per_ring))
    mesh = trimesh.Trimesh(np.vstack([rings.reshape(-1, 3), bottom_cap, top_cap]), np.asarray(faces), process=True)
    if mesh.volume < 0:  # the winding follows the rings' direction; make the normals point outwards
        mesh.invert()
    return mesh


def box(length_m: float, width_m: float, height_m: float) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(length_m, width_m, height_m))


def cylinder(radius_m: float, height_m: float) -> trimesh.Trimesh:
    return trimesh.creation.cylinder(radius=radius_m, height=height_m, sections=SECTIONS)


def bottle(radius_m: float, height_m: float, neck_radius_m: float) -> trimesh.Trimesh:
    r, h, n = radius_m, height_m, min(neck_radius_m, 0.9 * radius_m)
    return _revolve([
        (0.0, 0.0), (0.92 * r, 0.0), (r, 0.02 * h), (r, 0.62 * h),
        (0.75 * r, 0.74 * h), (n, 0.82 * h), (n, 0.97 * h), (1.1 * n, 0.975 * h), (1.1 * n, h), (0.0, h),
    ])


def _bowl_profile(r: float, h: float, w: float) -> tuple[list, list]:
    """Outer and inner (radius, z) wall curves of a bowl, from the foot up to the rim."""
    angles = np.linspace(0.0, math.pi / 2, 9)
    foot = 0.45 * r
    outer = [(foot + (r - foot) * math.sin(a), h * (1 - math.cos(a))) for a in angles]
    inner = [(max(foot + (r - foot) * math.sin(a) - w, 0.0), w + (h - w) * (1 - math.cos(a))) for a in angles]
    return outer, inner


def bowl(radius_m: float, height_m: float, wall_m: float) -> trimesh.Trimesh:
    """An open bowl: a quarter-ellipse outer wall on a foot ring, offset inwards by the wall."""
    outer, inner = _bowl_profile(radius_m, height_m, min(wall_m, 0.3 * height_m))
    return _revolve([(0.0, 0.0)] + outer + inner[::-1] + [(0.0, min(wall_m, 0.3 * height_m))])


def _tube_along_arc(center, major_r: float, minor_r: float, start: float, stop: float, rings: int = 12):
    """A capped tube swept along an arc in the x-z plane (angles measured from +x towards +z)."""
    ring_angles = np.linspace(0.0, 2 * math.pi, 12, endpoint=False)
    loops = []
    for a in np.linspace(start, stop, rings):
        spine = np.array([math.cos(a), 0.0, math.sin(a)])  # also the arc's radial direction
        loops.append([np.asarray(center) + major_r * spine
                      + minor_r * (math.cos(b) * spine + math.sin(b) * np.array([0.0, 1.0, 0.0])) for b in ring_angles])
    loops = np.asarray(loops)
    return capped_ring_mesh(loops, loops[0].mean(axis=0), loops[-1].mean(axis=0))


def _mug_handle(r: float, h: float, w: float, start_deg: float = -75.0, stop_deg: float = 75.0, rings: int = 12):
    handle_r = 0.32 * h
    return _tube_along_arc(
        center=(r - 0.25 * handle_r, 0.0, 0.5 * h), major_r=handle_r, minor_r=max(0.5 * w, 0.05 * handle_r) * 1.4,
        start=math.radians(start_deg), stop=math.radians(stop_deg), rings=rings,
    )


def mug(radius_m: float, height_m: float, wall_m: float) -> trimesh.Trimesh:
    r, h, w = radius_m, height_m, min(wall_m, 0.3 * radius_m)
    body = _revolve([(0.0, 0.0), (r, 0.0), (r, h), (r - w, h), (r - w, w), (0.0, w)])
    return trimesh.util.concatenate([body, _mug_handle(r, h, w)])


def ellipsoid(radius_x_m: float, radius_y_m: float, radius_z_m: float) -> trimesh.Trimesh:
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    sphere.apply_scale((radius_x_m, radius_y_m, radius_z_m))
    return sphere


def tube(radius_m: float, height_m: float, wall_m: float) -> trimesh.Trimesh:
    """A pipe section: a hollow cylinder about z."""
    return trimesh.creation.annulus(r_min=radius_m - min(wall_m, 0.5 * radius_m), r_max=radius_m, height=height_m,
                                    sections=SECTIONS)


def _l_profile(length_m: float, height_m: float, thickness_m: float) -> np.ndarray:
    """(6, 2) x-z outline of an angle profile: a flange along +x and a leg along +z, sharing the heel."""
    t = min(thickness_m, 0.4 * min(length_m, height_m))
    return np.array([(0.0, 0.0), (length_m, 0.0), (length_m, t), (t, t), (t, height_m), (0.0, height_m)])


def bracket(length_m: float, width_m: float, height_m: float, thickness_m: float) -> trimesh.Trimesh:
    """An angle bracket: the L profile extruded along y (the heel square is star-centre of the caps)."""
    outline = _l_profile(length_m, height_m, thickness_m)
    t = outline[2, 1]
    rings = np.stack([np.column_stack([outline[:, 0], np.full(6, y), outline[:, 1]]) for y in (-width_m / 2, width_m / 2)])
    return capped_ring_mesh(rings, np.array([t / 2, -width_m / 2, t / 2]), np.array([t / 2, width_m / 2, t / 2]))


def torus(major_radius_m: float, minor_radius_m: float) -> trimesh.Trimesh:
    """A ring (a rubber seal or a washer-like part) about z."""
    return trimesh.creation.torus(major_radius=major_radius_m, minor_radius=min(minor_radius_m, 0.8 * major_radius_m),
                                  major_sections=SECTIONS, minor_sections=16)


# --- convex collision parts for concave shapes --------------------------------------------------
# Bullet's triangle-mesh collision for moving bodies (GImpact) is ~100x slower than convex
# shapes, so concave templates collide as a compound of convex pieces that follow the surface.

COLLISION_SECTORS = 12
# Bullet's cost grows with the pieces that touch (each touching pair of pieces is a narrow-phase
# test with its own contacts), so the mug and bowl, the default classes with a cavity, use fewer,
# wider sectors: each piece follows the outer wall at three angles (the render mesh sticks out of
# it by at most r (1 - cos(pi / 2 sectors)), under 1 mm), while its inner face is the chord, so
# the cavity is a few millimetres narrower than drawn (objects inside it float, none sinks in).
CAVITY_SECTORS = 8


def _revolved_quads(quads_rz: list[list[tuple[float, float]]], sectors: int = COLLISION_SECTORS,
                    angles: int = 2) -> list[np.ndarray]:
    """Each profile polygon swept over each angular sector, sampled at ``angles`` angles across
    the sector, as the point set of one convex piece."""
    parts = []
    edges = np.linspace(0.0, 2 * math.pi, sectors + 1)
    for quad in quads_rz:
        rz = np.asarray(quad, float)
        for a0, a1 in zip(edges[:-1], edges[1:]):
            pts = [(r * math.cos(a), r * math.sin(a), z) for a in np.linspace(a0, a1, angles) for r, z in rz]
            parts.append(np.asarray(pts))
    return parts


def _disk(radius: float, z0: float, z1: float, sections: int = SECTIONS) -> np.ndarray:
    a = np.linspace(0.0, 2 * math.pi, sections, endpoint=False)
    ring = np.column_stack([radius * np.cos(a), radius * np.sin(a)])
    return np.vstack([np.column_stack([ring, np.full(sections, z)]) for z in (z0, z1)])


def _mug_parts(radius_m: float, height_m: float, wall_m: float) -> list[np.ndarray]:
    r, h, w = radius_m, height_m, min(wall_m, 0.3 * radius_m)
    parts = _revolved_quads([[(r - w, 0.0), (r, 0.0), (r, h), (r - w, h)]], CAVITY_SECTORS, angles=3)
    parts.append(_disk(r - w, 0.0, w, 2 * CAVITY_SECTORS))
    # two halves of the handle: each hull spans the chord of its 75-degree arc, so the handle's
    # hole is a little smaller than drawn
    for start, stop in ((-75, 0), (0, 75)):
        parts.append(_mug_handle(r, h, w, start, stop, rings=4).vertices)
    return parts


def _bowl_parts(radius_m: float, height_m: float, wall_m: float) -> list[np.ndarray]:
    w = min(wall_m, 0.3 * height_m)
    outer, inner = _bowl_profile(radius_m, height_m, w)
    quads = [outer[a:b + 1] + inner[a:b + 1][::-1] for a, b in ((0, 4), (4, 8))]
    return _revolved_quads(quads, CAVITY_SECTORS, angles=3) + [_disk(0.45 * radius_m, 0.0, w, 2 * CAVITY_SECTORS)]


def _tube_parts(radius_m: float, height_m: float, wall_m: float) -> list[np.ndarray]:
    inner = radius_m - min(wall_m, 0.5 * radius_m)
    h = height_m / 2
    return _revolved_quads([[(inner, -h), (radius_m, -h), (radius_m, h), (inner, h)]])


def _bracket_parts(length_m: float, width_m: float, height_m: float, thickness_m: float) -> list[np.ndarray]:
    outline = _l_profile(length_m, height_m, thickness_m)
    t = outline[2, 1]
    def slab(x0, x1, z0, z1):
        return np.array([(x, y, z) for x in (x0, x1) for y in (-width_m / 2, width_m / 2) for z in (z0, z1)])
    return [slab(0.0, length_m, 0.0, t), slab(0.0, t, t, height_m)]


def _torus_parts(major_radius_m: float, minor_radius_m: float) -> list[np.ndarray]:
    """Per sector, the tube's circular cross-sections at both ends (their hull hugs the surface)."""
    r = min(minor_radius_m, 0.8 * major_radius_m)
    circle = np.linspace(0.0, 2 * math.pi, 16, endpoint=False)
    edges = np.linspace(0.0, 2 * math.pi, COLLISION_SECTORS + 1)
    parts = []
    for a0, a1 in zip(edges[:-1], edges[1:]):
        parts.append(np.array([((major_radius_m + r * math.cos(b)) * math.cos(a), (major_radius_m + r * math.cos(b)) * math.sin(a),
                                r * math.sin(b)) for a in (a0, a1) for b in circle]))
    return parts


# --- semantic keypoints (docs/labels.md, "Keypoints"), in the builder's frame before re-centring --------------------

def _box_keypoints(length_m, width_m, height_m):
    hx, hy, hz = length_m / 2, width_m / 2, height_m / 2
    corners = [(f"corner_{'+' if sx > 0 else '-'}x{'+' if sy > 0 else '-'}y{'+' if sz > 0 else '-'}z",
                (sx * hx, sy * hy, sz * hz)) for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)]
    return corners + [("top_center", (0.0, 0.0, hz)), ("bottom_center", (0.0, 0.0, -hz))]


def _ring(prefix: str, radius: float, z: float):
    return [(f"{prefix}_{name}", (x * radius, y * radius, z))
            for name, x, y in (("+x", 1, 0), ("+y", 0, 1), ("-x", -1, 0), ("-y", 0, -1))]


def _cylinder_keypoints(radius_m, height_m):
    h = height_m / 2
    return [("top_center", (0.0, 0.0, h)), ("bottom_center", (0.0, 0.0, -h))] + \
        _ring("top_rim", radius_m, h) + _ring("bottom_rim", radius_m, -h)


def _bottle_keypoints(radius_m, height_m, neck_radius_m):
    return [("base_center", (0.0, 0.0, 0.0)), ("cap_top", (0.0, 0.0, height_m)),
            ("neck_base", (0.0, 0.0, 0.82 * height_m))] + _ring("shoulder", radius_m, 0.62 * height_m)


def _mug_keypoints(radius_m, height_m, wall_m):
    handle_r = 0.32 * height_m
    centre = np.array([radius_m - 0.25 * handle_r, 0.0, 0.5 * height_m])
    def on_handle(deg):
        a = math.radians(deg)
        return tuple(float(c) for c in centre + handle_r * np.array([math.cos(a), 0.0, math.sin(a)]))
    return [("base_center", (0.0, 0.0, 0.0)), ("rim_center", (0.0, 0.0, height_m))] + \
        _ring("rim", radius_m, height_m) + \
        [("handle_top", on_handle(75)), ("handle_outer", on_handle(0)), ("handle_bottom", on_handle(-75))]


def _bowl_keypoints(radius_m, height_m, wall_m):
    return [("base_center", (0.0, 0.0, 0.0)), ("inner_bottom", (0.0, 0.0, min(wall_m, 0.3 * height_m)))] + \
        _ring("rim", radius_m, height_m)


def _ellipsoid_keypoints(radius_x_m, radius_y_m, radius_z_m):
    return [("top", (0.0, 0.0, radius_z_m)), ("bottom", (0.0, 0.0, -radius_z_m)),
            ("+x", (radius_x_m, 0.0, 0.0)), ("+y", (0.0, radius_y_m, 0.0)),
            ("-x", (-radius_x_m, 0.0, 0.0)), ("-y", (0.0, -radius_y_m, 0.0))]


def _tube_keypoints(radius_m, height_m, wall_m):
    h = height_m / 2
    return [("top_center", (0.0, 0.0, h)), ("bottom_center", (0.0, 0.0, -h))] + \
        _ring("top_rim", radius_m, h) + _ring("bottom_rim", radius_m, -h)


def _bracket_keypoints(length_m, width_m, height_m, thickness_m):
    t = _l_profile(length_m, height_m, thickness_m)[2, 1]
    named = []
    for side, y in (("+y", width_m / 2), ("-y", -width_m / 2)):
        named += [(f"heel_{side}", (0.0, y, 0.0)), (f"flange_tip_{side}", (length_m, y, t / 2)),
                  (f"leg_tip_{side}", (t / 2, y, height_m))]
    return named


def _torus_keypoints(major_radius_m, minor_radius_m):
    r = min(minor_radius_m, 0.8 * major_radius_m)
    return _ring("outer", major_radius_m + r, 0.0) + _ring("inner", major_radius_m - r, 0.0)


_RING_EDGES = [("+x", "+y"), ("+y", "-x"), ("-x", "-y"), ("-y", "+x")]


def _box_skeleton(names: list[str]) -> list[tuple[str, str]]:
    """The twelve box edges: corner pairs that differ in one sign."""
    corners = [n for n in names if n.startswith("corner_")]
    return [(a, b) for i, a in enumerate(corners) for b in corners[i + 1:]
            if sum(x != y for x, y in zip(a[7:], b[7:])) == 1]


def _bracket_skeleton(names: list[str]) -> list[tuple[str, str]]:
    return [(f"heel_{side}", f"{end}_{side}") for side in ("+y", "-y") for end in ("flange_tip", "leg_tip")] + \
        [(f"{point}_+y", f"{point}_-y") for point in ("heel", "flange_tip", "leg_tip")]


def _rings_skeleton(axis: tuple[str, str] | None = None, extra: tuple = ()) -> Callable[[list[str]], list]:
    """Each named ring (``<prefix>_+x`` ... ``<prefix>_-y``) closed, then the axis, then ``extra``."""
    def skeleton(names: list[str]) -> list[tuple[str, str]]:
        edges = []
        for prefix in sorted({n.rsplit("_", 1)[0] for n in names if n[-2:] in ("+x", "+y", "-x", "-y") and "_" in n}):
            edges += [(f"{prefix}_{a}", f"{prefix}_{b}") for a, b in _RING_EDGES]
        return edges + ([axis] if axis else []) + list(extra)
    return skeleton


# --- superquadric parts (docs/labels.md, "Superquadrics"), in the builder's frame: see ShapeDef ------
# Box, can and fruit are single exact parts; bottle, mug and bowl are approximations whose fit
# quality is reported per category.

def _box_parts_sq(length_m, width_m, height_m):
    return [(0.1, 0.1, (length_m / 2, width_m / 2, height_m / 2), (0.0, 0.0, 0.0))]


def _cylinder_parts_sq(radius_m, height_m):
    return [(0.1, 1.0, (radius_m, radius_m, height_m / 2), (0.0, 0.0, 0.0))]


def _ellipsoid_parts_sq(radius_x_m, radius_y_m, radius_z_m):
    return [(1.0, 1.0, (radius_x_m, radius_y_m, radius_z_m), (0.0, 0.0, 0.0))]


def _bottle_parts_sq(radius_m, height_m, neck_radius_m):
    r, h, n = radius_m, height_m, min(neck_radius_m, 0.9 * radius_m)
    return [(0.1, 1.0, (r, r, 0.31 * h), (0.0, 0.0, 0.31 * h)),
            (0.4, 1.0, ((0.75 * r + n) / 2 + 0.1 * r, (0.75 * r + n) / 2 + 0.1 * r, 0.1 * h), (0.0, 0.0, 0.72 * h)),
            (0.1, 1.0, (1.05 * n, 1.05 * n, 0.09 * h), (0.0, 0.0, 0.91 * h))]


MUG_HANDLE_SEGMENTS = 5


def _mug_parts_sq(radius_m, height_m, wall_m):
    """The body, and the handle as short round-section pieces along its arc: one solid part would
    fill the handle's opening, which is not the mug."""
    handle_r = 0.32 * height_m
    minor = max(0.5 * min(wall_m, 0.3 * radius_m), 0.05 * handle_r) * 1.4
    centre = np.array([radius_m - 0.25 * handle_r, 0.0, 0.5 * height_m])  # the arc of _mug_handle
    edges = np.radians(np.linspace(-75.0, 75.0, MUG_HANDLE_SEGMENTS + 1))
    half_span = (edges[1] - edges[0]) / 2
    # each piece is a chord of the arc, put halfway between chord and arc so it strays least from the tube
    mid_radius = handle_r * (1 + math.cos(half_span)) / 2
    parts = [(0.1, 1.0, (radius_m, radius_m, height_m / 2), (0.0, 0.0, height_m / 2))]
    for a in (edges[:-1] + edges[1:]) / 2:
        parts.append((0.3, 1.0, (0.9 * minor, 0.9 * minor, handle_r * math.sin(half_span)),
                      tuple(centre + mid_radius * np.array([math.cos(a), 0.0, math.sin(a)])),
                      ((0.0, 1.0, 0.0), -math.degrees(a))))  # local z along the arc's tangent
    return parts


def _bowl_parts_sq(radius_m, height_m, wall_m):
    return [(0.5, 1.0, (0.85 * radius_m, 0.85 * radius_m, height_m / 2), (0.0, 0.0, height_m / 2))]


def _ring_segments_sq(mid_radius, radial_half, height_half, eps1, eps2, segments: int = 8):
    """A ring as ``segments`` pieces around z, each turned to face outwards."""
    tangential_half = math.pi * mid_radius / segments * 1.05  # a little overlap closes the gaps
    return [(eps1, eps2, (radial_half, tangential_half, height_half),
             (mid_radius * math.cos(a), mid_radius * math.sin(a), 0.0), ((0.0, 0.0, 1.0), math.degrees(a)))
            for a in np.linspace(0.0, 2 * math.pi, segments, endpoint=False)]


def _tube_parts_sq(radius_m, height_m, wall_m):
    w = min(wall_m, 0.5 * radius_m)
    return _ring_segments_sq(radius_m - w / 2, w / 2, height_m / 2, 0.1, 0.1)


def _bracket_parts_sq(length_m, width_m, height_m, thickness_m):
    t = _l_profile(length_m, height_m, thickness_m)[2, 1]
    return [(0.1, 0.1, (length_m / 2, width_m / 2, t / 2), (length_m / 2, 0.0, t / 2)),
            (0.1, 0.1, (t / 2, width_m / 2, (height_m - t) / 2), (t / 2, 0.0, (height_m + t) / 2))]


def _torus_parts_sq(major_radius_m, minor_radius_m):
    r = min(minor_radius_m, 0.8 * major_radius_m)
    return _ring_segments_sq(major_radius_m, r, r, 1.0, 1.0)


# --- one definition per shape ------------------------------------------------------------------

HALF_TURNS_XYZ = {"rot_z_180": ((0.0, 0.0, 1.0), 180.0), "rot_x_180": ((1.0, 0.0, 0.0), 180.0),
                  "rot_y_180": ((0.0, 1.0, 0.0), 180.0)}
SPIN_Z = {"rot_z": ((0.0, 0.0, 1.0), None)}


@dataclass(frozen=True)
class ShapeDef:
    """Everything a procedural shape is, in its builder's frame (before re-centring on the centre
    of mass); every builder takes the shape's dimensions as keyword arguments, in metres."""

    mesh: Callable[..., trimesh.Trimesh]
    keypoints: Callable[..., list[tuple[str, tuple[float, float, float]]]]
    skeleton: Callable[[list[str]], list[tuple[str, str]]]
    # (eps1, eps2, (a_x, a_y, a_z), centre[, (axis, angle in degrees): the part's rotation, default none])
    superquadric_parts: Callable[..., list[tuple]]
    # name -> rotation about an axis through the centre of mass: (axis, angle in degrees; None = any angle)
    symmetries: Mapping[str, tuple[tuple[float, float, float], float | None]] = field(default_factory=dict)
    collision_parts: Callable[..., list[np.ndarray]] | None = None  # None: the mesh's convex hull

    def parameters(self) -> list[str]:
        return list(inspect.signature(self.mesh).parameters)


SHAPES: Mapping[str, ShapeDef] = MappingProxyType({
    "box": ShapeDef(box, _box_keypoints, _box_skeleton, _box_parts_sq, HALF_TURNS_XYZ),
    "cylinder": ShapeDef(cylinder, _cylinder_keypoints, _rings_skeleton(("top_center", "bottom_center")),
                         _cylinder_parts_sq, {**SPIN_Z, "rot_x_180": HALF_TURNS_XYZ["rot_x_180"]}),
    "bottle": ShapeDef(bottle, _bottle_keypoints, _rings_skeleton(("base_center", "cap_top")), _bottle_parts_sq, SPIN_Z),
    "mug": ShapeDef(mug, _mug_keypoints, _rings_skeleton(("base_center", "rim_center"), (
        ("handle_top", "handle_outer"), ("handle_outer", "handle_bottom"))), _mug_parts_sq,
        collision_parts=_mug_parts),  # the handle breaks every rotation
    "bowl": ShapeDef(bowl, _bowl_keypoints, _rings_skeleton(("base_center", "inner_bottom")), _bowl_parts_sq, SPIN_Z,
                     collision_parts=_bowl_parts),
    # a three-axis ellipsoid: half turns about each axis
    "ellipsoid": ShapeDef(ellipsoid, _ellipsoid_keypoints, _rings_skeleton(("top", "bottom"), tuple(_RING_EDGES)),
                          _ellipsoid_parts_sq, HALF_TURNS_XYZ),
    "tube": ShapeDef(tube, _tube_keypoints, _rings_skeleton(("top_center", "bottom_center")), _tube_parts_sq,
                     {**SPIN_Z, "rot_x_180": HALF_TURNS_XYZ["rot_x_180"]}, collision_parts=_tube_parts),
    "bracket": ShapeDef(bracket, _bracket_keypoints, _bracket_skeleton, _bracket_parts_sq,
                        collision_parts=_bracket_parts),  # unequal legs break every rotation
    "torus": ShapeDef(torus, _torus_keypoints, _rings_skeleton(), _torus_parts_sq,
                      {**SPIN_Z, "rot_x_180": HALF_TURNS_XYZ["rot_x_180"]}, collision_parts=_torus_parts),
})


def object_geometry(shape: str, dimensions: dict[str, float]) -> tuple[trimesh.Trimesh, list[np.ndarray]]:
    """(mesh, convex collision parts) of one instance, origin at its centre of mass, in metres.

    The parts list is empty for shapes that collide as the convex hull of the whole mesh.
    """
    mesh, parts, _ = _cached_geometry(shape, tuple(sorted(dimensions.items())))
    return mesh.copy(), [p.copy() for p in parts]


def object_superquadric_parts(shape: str, dimensions: dict[str, float]) -> list[tuple]:
    """[(eps1, eps2, (a_x, a_y, a_z), centre, (axis, angle_deg))] in the object frame (origin at the centre of mass)."""
    return list(_cached_geometry(shape, tuple(sorted(dimensions.items())))[2][1])


def object_keypoints(shape: str, dimensions: dict[str, float]) -> tuple[list[str], np.ndarray]:
    """(names, (K, 3) points) in the object frame of ``object_geometry`` (origin at the centre of mass)."""
    _, _, ((names, points), _) = _cached_geometry(shape, tuple(sorted(dimensions.items())))
    return list(names), points.copy()


@lru_cache(maxsize=64)  # a scene's objects (reused by recipe, physics, labels); bounded for long runs
def _cached_geometry(shape: str, dimensions: tuple) -> tuple[trimesh.Trimesh, list[np.ndarray], tuple]:
    definition, dimensions = SHAPES[shape], dict(dimensions)
    mesh = definition.mesh(**dimensions)
    centre = mesh.center_mass if mesh.is_volume else mesh.bounds.mean(axis=0)
    mesh.apply_translation(-centre)
    parts = [p - centre for p in definition.collision_parts(**dimensions)] if definition.collision_parts else []
    named = definition.keypoints(**dimensions)
    keypoints = ([n for n, _ in named], np.array([p for _, p in named], dtype=float) - centre)
    superquadrics = [(part[0], part[1], part[2], tuple(np.asarray(part[3]) - centre),
                      part[4] if len(part) > 4 else ((0.0, 0.0, 1.0), 0.0))
                     for part in definition.superquadric_parts(**dimensions)]
    return mesh, parts, (keypoints, superquadrics)


# --- the bin --------------------------------------------------------------------------------

def rounded_rectangle(length: float, width: float, radius: float, corner_segments: int = 6) -> np.ndarray:
    """(M, 2) counter-clockwise outline of a rectangle centred at the origin with rounded corners."""
    radius = max(0.0, min(radius, 0.5 * min(length, width) - 1e-6))
    hx, hy = length / 2 - radius, width / 2 - radius
    points = []
    for cx, cy, start in ((hx, hy, 0.0), (-hx, hy, 0.5 * math.pi), (-hx, -hy, math.pi), (hx, -hy, 1.5 * math.pi)):
        for k in range(corner_segments + 1):
            a = start + 0.5 * math.pi * k / corner_segments
            points.append((cx + radius * math.cos(a), cy + radius * math.sin(a)))
    return np.asarray(points)


def bin_inner_floor_half_extents(length, width, height, wall, floor, draft_deg) -> tuple[float, float]:
    """Half extents (x, y) of the inner floor rectangle (ignoring corner rounding)."""
    inset = wall + (height - floor) * math.tan(math.radians(draft_deg))
    return length / 2 - inset, width / 2 - inset


def bin_mesh(length, width, height, wall, floor, draft_deg, corner_radius) -> trimesh.Trimesh:
    """A closed open-top container standing on z = 0; (length, width) is the outer rim footprint."""
    tan = math.tan(math.radians(draft_deg))
    outer_taper = height * tan
    inner_taper = (height - floor) * tan
    loops = [
        (rounded_rectangle(length - 2 * outer_taper, width - 2 * outer_taper, corner_radius - outer_taper), 0.0),
        (rounded_rectangle(length, width, corner_radius), height),
        (rounded_rectangle(length - 2 * wall, width - 2 * wall, corner_radius - wall), height),
        (rounded_rectangle(length - 2 * (wall + inner_taper), width - 2 * (wall + inner_taper),
                           corner_radius - wall - inner_taper), floor),
    ]
    m = len(loops[0][0])
    rings = np.stack([np.column_stack([xy, np.full(m, z)]) for xy, z in loops])
    return capped_ring_mesh(rings, np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, floor]))


# --- VDA KLT small load carriers ------------------------------------------------------------------

@dataclass(frozen=True)
class KltSize:
    length_m: float  # outer, over the stacking rim (the VDA 4500 module size)
    width_m: float
    height_m: float


# The VDA 4500 KLT family by name: footprint 300x200 to 600x400 mm, heights 147 and 280 mm.
KLT_SIZES = MappingProxyType({
    "3147": KltSize(0.3, 0.2, 0.147), "4147": KltSize(0.4, 0.3, 0.147), "4280": KltSize(0.4, 0.3, 0.28),
    "6147": KltSize(0.6, 0.4, 0.147), "6280": KltSize(0.6, 0.4, 0.28),
})
# Shared moulding features (millimetre-scale, as measured on common KLTs; not part of the standard).
KLT_WALL_M = 0.004
KLT_FLOOR_M = 0.004
KLT_DRAFT_DEG = 1.5
KLT_CORNER_RADIUS_M = 0.025  # outer, at the rim; the inner corner radius is this less rim and wall
KLT_RIM_WIDTH_M = 0.008  # the stacking rim stands out this far beyond the wall
KLT_RIM_HEIGHT_M = 0.014
KLT_HANDLE_TOP_BELOW_RIM_M = 0.022
KLT_HANDLE_HEIGHT_M = 0.03
KLT_RIB_THICKNESS_M = 0.004
KLT_RIB_SPACING_M = 0.1


def klt_shell_footprint(length: float, width: float, corner_radius: float) -> tuple[float, float, float]:
    """(length, width, corner radius) of the wall's outer top edge, inside the stacking rim."""
    return length - 2 * KLT_RIM_WIDTH_M, width - 2 * KLT_RIM_WIDTH_M, corner_radius - KLT_RIM_WIDTH_M


def _with_handle_points(outline: np.ndarray, half_length: float, handle_half_width: float) -> tuple[np.ndarray, list[int]]:
    """The rounded rectangle with points at y = -+handle_half_width on both short sides (x = +-half_length),
    and the indices j of the outline segments (j, j + 1) that the handle openings span."""
    points = list(map(tuple, outline))
    per_corner = len(points) // 4
    # +x side: from the last corner's end (y < 0) round to the first point (y > 0); -x side between corners 2 and 3
    plus = [(half_length, -handle_half_width), (half_length, handle_half_width)]
    minus = [(-half_length, handle_half_width), (-half_length, -handle_half_width)]
    points = points[:2 * per_corner] + minus + points[2 * per_corner:] + plus
    return np.asarray(points), [2 * per_corner, len(points) - 2]


def klt_mesh(length, width, height, wall, floor, draft_deg, corner_radius) -> trimesh.Trimesh:
    """A KLT standing on z = 0: a drafted shell with rounded inner corners and a handle opening through
    each short wall, the stacking rim around its top, and vertical ribs on the outer walls.

    The pieces are closed meshes that overlap inside the wall (no boolean step is needed), so the inner
    surfaces, the ones objects touch, are exactly the shell's.
    """
    tan = math.tan(math.radians(draft_deg))
    shell_length, shell_width, shell_radius = klt_shell_footprint(length, width, corner_radius)
    z1 = height - KLT_HANDLE_TOP_BELOW_RIM_M - KLT_HANDLE_HEIGHT_M
    z2 = height - KLT_HANDLE_TOP_BELOW_RIM_M
    handle_half = 0.5 * min(0.1, 0.4 * width)

    def ring(inset: float, z: float) -> tuple[np.ndarray, list[int]]:
        outline = rounded_rectangle(shell_length - 2 * inset, shell_width - 2 * inset, shell_radius - inset)
        xy, hole = _with_handle_points(outline, shell_length / 2 - inset, handle_half)
        return np.column_stack([xy, np.full(len(xy), z)]), hole

    # outer surface bottom to top, then inner surface top to floor; the openings lie between z1 and z2
    heights = [(0.0, 0.0), (z1, 0.0), (z2, 0.0), (height, 0.0), (height, wall), (z2, wall), (z1, wall), (floor, wall)]
    rings, holes = zip(*[ring(inset + (height - z) * tan, z) for z, inset in heights])
    holes, m = holes[0], len(rings[0])
    vertices = np.vstack([*rings, [[0.0, 0.0, 0.0], [0.0, 0.0, floor]]])
    index = lambda r, j: r * m + j % m  # noqa: E731
    faces = []
    for r in range(len(rings) - 1):
        for j in range(m):
            if r in (1, 5) and j in holes:  # the opening: no wall here, on the outside or the inside
                continue
            faces += [(index(r, j), index(r, j + 1), index(r + 1, j + 1)), (index(r, j), index(r + 1, j + 1), index(r + 1, j))]
    for j in holes:  # the opening's sill, lintel and two reveals join the outer and inner surfaces
        for a, b in ((index(1, j), index(1, j + 1)), (index(2, j + 1), index(2, j))):
            inner = {1: 6, 2: 5}[a // m]
            faces += [(a, b, index(inner, b % m)), (a, index(inner, b % m), index(inner, a % m))]
        for k in (j, j + 1):
            faces += [(index(1, k), index(2, k), index(5, k)), (index(1, k), index(5, k), index(6, k))]
    bottom, top, last = len(vertices) - 2, len(vertices) - 1, len(rings) - 1
    for j in range(m):
        faces += [(bottom, index(0, j + 1), index(0, j)), (top, index(last, j), index(last, j + 1))]
    shell = trimesh.Trimesh(vertices, np.asarray(faces), process=True)
    trimesh.repair.fix_normals(shell)

    # the rim: a band from the rim's outer edge into the middle of the wall
    rim_rings = [np.column_stack([rounded_rectangle(length - 2 * d, width - 2 * d, corner_radius - d), np.full(len(
        rounded_rectangle(length, width, corner_radius)), z)]) for z, d in (
        (height - KLT_RIM_HEIGHT_M, 0.0), (height, 0.0), (height, KLT_RIM_WIDTH_M + wall / 2),
        (height - KLT_RIM_HEIGHT_M, KLT_RIM_WIDTH_M + wall / 2))]
    rim = trimesh.Trimesh(np.vstack(rim_rings), _ring_band_faces(len(rim_rings), len(rim_rings[0])), process=True)
    trimesh.repair.fix_normals(rim)

    pieces = [shell, rim]
    rib_top = height - KLT_RIM_HEIGHT_M
    for axis, half_along, half_across in ((0, shell_length / 2, shell_width / 2), (1, shell_width / 2, shell_length / 2)):
        count = max(1, int(round(2 * (half_along - shell_radius) / KLT_RIB_SPACING_M)) - 1)
        positions = np.linspace(-1, 1, count + 2)[1:-1] * (half_along - shell_radius)
        if axis == 1:  # short sides: keep clear of the handle opening
            positions = positions[np.abs(positions) > handle_half + KLT_RIB_THICKNESS_M] if count > 1 else np.array(
                [-(handle_half + half_along - shell_radius) / 2, (handle_half + half_along - shell_radius) / 2])
        for sign in (-1, 1):
            for p in positions:
                corners = []
                for z in (KLT_FLOOR_M, rib_top):
                    wall_face = half_across - (height - z) * tan  # the wall's outer face at this height
                    for across in (wall_face - wall / 2, half_across + KLT_RIM_WIDTH_M - 0.001):
                        for along in (p - KLT_RIB_THICKNESS_M / 2, p + KLT_RIB_THICKNESS_M / 2):
                            point = [along, sign * across, z] if axis == 0 else [sign * across, along, z]
                            corners.append(point)
                pieces.append(trimesh.convex.convex_hull(np.asarray(corners)))
    return trimesh.util.concatenate(pieces)


def _ring_band_faces(count: int, per_ring: int) -> np.ndarray:
    """Quads between consecutive rings of a closed band of rings (the last joins the first)."""
    faces = []
    for ring in range(count):
        nxt = (ring + 1) % count
        for j in range(per_ring):
            a0, a1 = ring * per_ring + j, ring * per_ring + (j + 1) % per_ring
            b0, b1 = nxt * per_ring + j, nxt * per_ring + (j + 1) % per_ring
            faces += [(a0, a1, b1), (a0, b1, b0)]
    return np.asarray(faces)
