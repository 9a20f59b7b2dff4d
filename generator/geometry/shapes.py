"""Procedural object shapes (pure numpy/trimesh): meshes, collision pieces, keypoints, skeletons, superquadric parts.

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
