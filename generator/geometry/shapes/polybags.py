"""A sealed film bag (a polybag, a padded mailer): a pillow over length x width whose two film faces
meet at the perimeter; ``height_m`` is how padded it is (its thickness at the middle: a few
millimetres for a flat bag, centimetres for a padded one). The ends (x = +-length / 2) are its seals.

Keypoints lie on mesh vertices (the cloth labels follow them): the four corners, three points along
each end seal, and the middle of each face."""

from __future__ import annotations

import numpy as np
import trimesh

from generator.geometry.shapes import sheets
from generator.geometry.shapes.construction import HALF_TURNS_XYZ

SYMMETRIES = HALF_TURNS_XYZ
SEAL_POINTS = 3  # at a quarter, half and three quarters of each end seal


def _pillow(length_m, width_m, height_m) -> sheets.Pillow:
    step = sheets.spacing(2 * length_m * width_m)
    xs = np.linspace(-length_m / 2, length_m / 2, sheets.cells(length_m, step) + 1)
    ys = np.linspace(-width_m / 2, width_m / 2, sheets.cells(width_m, step) + 1)
    half = height_m / 2 * np.outer(sheets.seam_profile(2 * xs / length_m), sheets.seam_profile(2 * ys / width_m))
    return sheets.Pillow(xs, ys, half, 0, axes=(0, 2, 1))


def polybag(length_m: float, width_m: float, height_m: float) -> trimesh.Trimesh:
    return _pillow(length_m, width_m, height_m).mesh()


def keypoints(length_m, width_m, height_m):
    bag = _pillow(length_m, width_m, height_m)
    nx, ny = len(bag.across) - 1, len(bag.along) - 1
    named = [(f"corner_{sx}x{sy}y", bag.point(i, "front", j))
             for sx, i in (("+", nx), ("-", 0)) for sy, j in (("+", ny), ("-", 0))]
    for sx, i in (("+", nx), ("-", 0)):
        named += [(f"seal_{sx}x_{k}", bag.point(i, "front", (k + 1) * ny // (SEAL_POINTS + 1))) for k in range(SEAL_POINTS)]
    named += [("middle_top", bag.point(nx // 2, "front", ny // 2)), ("middle_bottom", bag.point(nx // 2, "back", ny // 2))]
    return [(name, tuple(float(c) for c in p)) for name, p in named]


def skeleton(names: list[str]) -> list[tuple[str, str]]:
    """The perimeter: each end seal from corner to corner, and the two folded sides."""
    edges = []
    for sx in "+-":
        chain = [f"corner_{sx}x-y"] + [f"seal_{sx}x_{k}" for k in range(SEAL_POINTS)] + [f"corner_{sx}x+y"]
        edges += list(zip(chain, chain[1:]))
    return edges + [("corner_+x+y", "corner_-x+y"), ("corner_+x-y", "corner_-x-y")]


def superquadric_parts(length_m, width_m, height_m):
    # the seam profile (1 - t^4 along x and y) is a rounded box in plan, lens-like in section
    return [(0.6, 0.3, (length_m / 2, width_m / 2, height_m / 2), (0.0, 0.0, 0.0))]
