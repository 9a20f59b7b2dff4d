"""A box (a carton, a block): one exact superquadric, half turns about each axis."""

from __future__ import annotations

import trimesh

from generator.geometry.shapes.construction import HALF_TURNS_XYZ

SYMMETRIES = HALF_TURNS_XYZ


def box(length_m: float, width_m: float, height_m: float) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=(length_m, width_m, height_m))


def keypoints(length_m, width_m, height_m):
    hx, hy, hz = length_m / 2, width_m / 2, height_m / 2
    corners = [(f"corner_{'+' if sx > 0 else '-'}x{'+' if sy > 0 else '-'}y{'+' if sz > 0 else '-'}z",
                (sx * hx, sy * hy, sz * hz)) for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)]
    return corners + [("top_center", (0.0, 0.0, hz)), ("bottom_center", (0.0, 0.0, -hz))]


def skeleton(names: list[str]) -> list[tuple[str, str]]:
    """The twelve box edges: corner pairs that differ in one sign."""
    corners = [n for n in names if n.startswith("corner_")]
    return [(a, b) for i, a in enumerate(corners) for b in corners[i + 1:]
            if sum(x != y for x, y in zip(a[7:], b[7:])) == 1]


def superquadric_parts(length_m, width_m, height_m):
    return [(0.1, 0.1, (length_m / 2, width_m / 2, height_m / 2), (0.0, 0.0, 0.0))]
