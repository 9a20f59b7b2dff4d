"""An angle bracket: an L profile extruded along y. Unequal legs break every rotation, so it
has no symmetries; it collides as its two slabs."""

from __future__ import annotations

import numpy as np
import trimesh

from generator.geometry.shapes.construction import capped_ring_mesh

SYMMETRIES: dict = {}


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


def collision_parts(length_m: float, width_m: float, height_m: float, thickness_m: float) -> list[np.ndarray]:
    outline = _l_profile(length_m, height_m, thickness_m)
    t = outline[2, 1]
    def slab(x0, x1, z0, z1):
        return np.array([(x, y, z) for x in (x0, x1) for y in (-width_m / 2, width_m / 2) for z in (z0, z1)])
    return [slab(0.0, length_m, 0.0, t), slab(0.0, t, t, height_m)]


def keypoints(length_m, width_m, height_m, thickness_m):
    t = _l_profile(length_m, height_m, thickness_m)[2, 1]
    named = []
    for side, y in (("+y", width_m / 2), ("-y", -width_m / 2)):
        named += [(f"heel_{side}", (0.0, y, 0.0)), (f"flange_tip_{side}", (length_m, y, t / 2)),
                  (f"leg_tip_{side}", (t / 2, y, height_m))]
    return named


def skeleton(names: list[str]) -> list[tuple[str, str]]:
    return [(f"heel_{side}", f"{end}_{side}") for side in ("+y", "-y") for end in ("flange_tip", "leg_tip")] + \
        [(f"{point}_+y", f"{point}_-y") for point in ("heel", "flange_tip", "leg_tip")]


def superquadric_parts(length_m, width_m, height_m, thickness_m):
    t = _l_profile(length_m, height_m, thickness_m)[2, 1]
    return [(0.1, 0.1, (length_m / 2, width_m / 2, t / 2), (length_m / 2, 0.0, t / 2)),
            (0.1, 0.1, (t / 2, width_m / 2, (height_m - t) / 2), (t / 2, 0.0, (height_m + t) / 2))]
