"""What several shapes are built from: mesh helpers (revolved profiles, ring sweeps, convex
sectors) and the named rings that their keypoints, skeletons and superquadric segments share."""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
import trimesh

SECTIONS = 32
COLLISION_SECTORS = 12
# Bullet's cost grows with the pieces that touch (each touching pair of pieces is a narrow-phase
# test with its own contacts), so the mug and bowl, the default classes with a cavity, use fewer,
# wider sectors: each piece follows the outer wall at three angles (the render mesh sticks out of
# it by at most r (1 - cos(pi / 2 sectors)), under 1 mm), while its inner face is the chord, so
# the cavity is a few millimetres narrower than drawn (objects inside it float, none sinks in).
CAVITY_SECTORS = 8

HALF_TURNS_XYZ = {"rot_z_180": ((0.0, 0.0, 1.0), 180.0), "rot_x_180": ((1.0, 0.0, 0.0), 180.0),
                  "rot_y_180": ((0.0, 1.0, 0.0), 180.0)}
SPIN_Z = {"rot_z": ((0.0, 0.0, 1.0), None)}
# a body of revolution about z with equal ends: any spin about z, and a half turn about x
SPIN_Z_AND_FLIP = {**SPIN_Z, "rot_x_180": HALF_TURNS_XYZ["rot_x_180"]}


# --- meshes --------------------------------------------------------------------------------------

def revolve(profile_rz: list[tuple[float, float]]) -> trimesh.Trimesh:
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


def tube_along_arc(center, major_r: float, minor_r: float, start: float, stop: float, rings: int = 12):
    """A capped tube swept along an arc in the x-z plane (angles measured from +x towards +z)."""
    ring_angles = np.linspace(0.0, 2 * math.pi, 12, endpoint=False)
    loops = []
    for a in np.linspace(start, stop, rings):
        spine = np.array([math.cos(a), 0.0, math.sin(a)])  # also the arc's radial direction
        loops.append([np.asarray(center) + major_r * spine
                      + minor_r * (math.cos(b) * spine + math.sin(b) * np.array([0.0, 1.0, 0.0])) for b in ring_angles])
    loops = np.asarray(loops)
    return capped_ring_mesh(loops, loops[0].mean(axis=0), loops[-1].mean(axis=0))


# --- convex collision pieces ----------------------------------------------------------------------
# Bullet's triangle-mesh collision for moving bodies (GImpact) is ~100x slower than convex
# shapes, so concave templates collide as a compound of convex pieces that follow the surface.

def revolved_quads(quads_rz: list[list[tuple[float, float]]], sectors: int = COLLISION_SECTORS,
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


def disk(radius: float, z0: float, z1: float, sections: int = SECTIONS) -> np.ndarray:
    a = np.linspace(0.0, 2 * math.pi, sections, endpoint=False)
    ring = np.column_stack([radius * np.cos(a), radius * np.sin(a)])
    return np.vstack([np.column_stack([ring, np.full(sections, z)]) for z in (z0, z1)])


# --- named rings: keypoints, skeletons, superquadric segments --------------------------------------

RING_EDGES = [("+x", "+y"), ("+y", "-x"), ("-x", "-y"), ("-y", "+x")]


def ring_keypoints(prefix: str, radius: float, z: float):
    return [(f"{prefix}_{name}", (x * radius, y * radius, z))
            for name, x, y in (("+x", 1, 0), ("+y", 0, 1), ("-x", -1, 0), ("-y", 0, -1))]


def rings_skeleton(axis: tuple[str, str] | None = None, extra: tuple = ()) -> Callable[[list[str]], list]:
    """Each named ring (``<prefix>_+x`` ... ``<prefix>_-y``) closed, then the axis, then ``extra``."""
    def skeleton(names: list[str]) -> list[tuple[str, str]]:
        edges = []
        for prefix in sorted({n.rsplit("_", 1)[0] for n in names if n[-2:] in ("+x", "+y", "-x", "-y") and "_" in n}):
            edges += [(f"{prefix}_{a}", f"{prefix}_{b}") for a, b in RING_EDGES]
        return edges + ([axis] if axis else []) + list(extra)
    return skeleton


def ring_segments_sq(mid_radius, radial_half, height_half, eps1, eps2, segments: int = 8):
    """A ring as ``segments`` superquadric pieces around z, each turned to face outwards."""
    tangential_half = math.pi * mid_radius / segments * 1.05  # a little overlap closes the gaps
    return [(eps1, eps2, (radial_half, tangential_half, height_half),
             (mid_radius * math.cos(a), mid_radius * math.sin(a), 0.0), ((0.0, 0.0, 1.0), math.degrees(a)))
            for a in np.linspace(0.0, 2 * math.pi, segments, endpoint=False)]
