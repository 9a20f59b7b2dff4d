"""A cloth (a towel, a rag): an open rectangular sheet, length along x, width along y, a regular
triangle grid at z = 0. Not watertight: it has no inside, volume or centre of mass, only an area.

Keypoints on grid vertices: the four corners, the middle of each edge and the centre."""

from __future__ import annotations

import numpy as np
import trimesh

from generator.geometry.shapes import sheets
from generator.geometry.shapes.construction import HALF_TURNS_XYZ

SYMMETRIES = HALF_TURNS_XYZ
# Its superquadric: a slab this half thick whose top face is the sheet. A part centred on the sheet
# would put every point of it on a ray from its centre to its rim (fit quality and the labels'
# radial distance measure along such rays), so the slab lies under the sheet.
SHEET_HALF_THICKNESS_M = 0.001


def _grid(length_m, width_m) -> tuple[np.ndarray, np.ndarray]:
    step = sheets.spacing(length_m * width_m)
    return (np.linspace(-length_m / 2, length_m / 2, sheets.cells(length_m, step) + 1),
            np.linspace(-width_m / 2, width_m / 2, sheets.cells(width_m, step) + 1))


def cloth(length_m: float, width_m: float) -> trimesh.Trimesh:
    return sheets.grid_sheet(*_grid(length_m, width_m))


def keypoints(length_m, width_m):
    xs, ys = _grid(length_m, width_m)
    x, y = xs[[-1, 0]], ys[[-1, 0]]  # the outermost nodes, +side first
    named = [(f"corner_{sx}x{sy}y", (px, py, 0.0)) for sx, px in zip("+-", x) for sy, py in zip("+-", y)]
    named += [(f"edge_{s}x", (px, ys[len(ys) // 2], 0.0)) for s, px in zip("+-", x)]
    named += [(f"edge_{s}y", (xs[len(xs) // 2], py, 0.0)) for s, py in zip("+-", y)]
    named.append(("centre", (xs[len(xs) // 2], ys[len(ys) // 2], 0.0)))
    return [(name, tuple(float(c) for c in p)) for name, p in named]


def skeleton(names: list[str]) -> list[tuple[str, str]]:
    """The hem: corner, edge middle, corner, all round."""
    ring = ["corner_+x+y", "edge_+y", "corner_-x+y", "edge_-x", "corner_-x-y", "edge_-y", "corner_+x-y", "edge_+x"]
    return list(zip(ring, ring[1:] + ring[:1]))


def superquadric_parts(length_m, width_m):
    return [(0.1, 0.1, (length_m / 2, width_m / 2, SHEET_HALF_THICKNESS_M), (0.0, 0.0, -SHEET_HALF_THICKNESS_M))]
