"""A pouch: a stand-up pouch (a gusseted floor, thickest at the bottom, sealed across the top) or,
for a gusset under ``FLAT_BELOW_M``, a flat sachet sealed at the top and the bottom, ``gusset_m``
thick at its middle. Width along x, height along z (it stands on its floor), thickness along y.

Keypoints on mesh vertices: the four corners, three points along the top seal and along the bottom
(the floor's middle line, or the bottom seal), and the middle of the front and the back."""

from __future__ import annotations

import numpy as np
import trimesh

from generator.geometry.shapes import sheets

SYMMETRIES = {"rot_z_180": ((0.0, 0.0, 1.0), 180.0)}  # front and back swap
FLAT_BELOW_M = 0.015  # a narrower gusset is a flat sachet
LINE_POINTS = 3


def _pillow(width_m, height_m, gusset_m) -> sheets.Pillow:
    flat = gusset_m < FLAT_BELOW_M
    step = sheets.spacing(2 * width_m * height_m + (0 if flat else width_m * gusset_m))
    xs = np.linspace(-width_m / 2, width_m / 2, sheets.cells(width_m, step) + 1)
    zs = np.linspace(0.0, height_m, sheets.cells(height_m, step) + 1)
    across = sheets.seam_profile(2 * xs / width_m)
    if flat:
        along, floor = sheets.seam_profile(2 * zs / height_m - 1), 0
    else:  # widest at the floor, closing to the top seal
        along, floor = 1.0 - (zs / height_m) ** 2, 2 * max(1, int(np.ceil(gusset_m / (2 * step))))
    return sheets.Pillow(xs, zs, gusset_m / 2 * np.outer(across, along), floor, axes=(0, 1, 2))


def pouch(width_m: float, height_m: float, gusset_m: float) -> trimesh.Trimesh:
    return _pillow(width_m, height_m, gusset_m).mesh()


def keypoints(width_m, height_m, gusset_m):
    bag = _pillow(width_m, height_m, gusset_m)
    nx, nz = len(bag.across) - 1, len(bag.along) - 1
    named = [(f"corner_{end}_{sx}x", bag.point(i, "front", j))
             for end, j in (("top", nz), ("bottom", 0)) for sx, i in (("+", nx), ("-", 0))]
    columns = [(k + 1) * nx // (LINE_POINTS + 1) for k in range(LINE_POINTS)]
    named += [(f"seal_top_{k}", bag.point(i, "front", nz)) for k, i in enumerate(columns)]
    # the floor's middle line (level floor / 2 lies at thickness 0); a flat sachet's bottom seal
    named += [(f"bottom_{k}", bag.point(i, "floor", bag.floor // 2) if bag.floor else bag.point(i, "front", 0))
              for k, i in enumerate(columns)]
    named += [("middle_front", bag.point(nx // 2, "front", nz // 2)), ("middle_back", bag.point(nx // 2, "back", nz // 2))]
    return [(name, tuple(float(c) for c in p)) for name, p in named]


def skeleton(names: list[str]) -> list[tuple[str, str]]:
    """The outline: the top seal, the sides and the bottom line, corner to corner."""
    top = ["corner_top_-x"] + [f"seal_top_{k}" for k in range(LINE_POINTS)] + ["corner_top_+x"]
    bottom = ["corner_bottom_-x"] + [f"bottom_{k}" for k in range(LINE_POINTS)] + ["corner_bottom_+x"]
    return (list(zip(top, top[1:])) + list(zip(bottom, bottom[1:]))
            + [("corner_top_-x", "corner_bottom_-x"), ("corner_top_+x", "corner_bottom_+x")])


def superquadric_parts(width_m, height_m, gusset_m):
    return [(0.6, 0.3, (width_m / 2, gusset_m / 2, height_m / 2), (0.0, 0.0, height_m / 2))]
