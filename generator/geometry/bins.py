"""The bins (pure numpy/trimesh): the plain euro container and the VDA KLT with rim, ribs and handles."""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np
import trimesh

from generator.geometry.shapes import capped_ring_mesh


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
