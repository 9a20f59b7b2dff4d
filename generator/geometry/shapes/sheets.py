"""What the deformable shapes (polybag, pouch, cloth) are built from: near-uniform triangle grids
that Blender's cloth solver runs on, one vertex per grid node in a fixed order.

The cloth solver's springs run along the mesh edges and its cost grows with the vertex count, so
the grid spacing is chosen per instance: about ``TARGET_VERTICES`` vertices (190-290 over the
templates' ranges), spacing kept within ``MIN_SPACING_M``-``MAX_SPACING_M`` (cell diagonals up
to 42 mm). At 1300 vertices (9 mm) a logistics scene's six sheets took 22-37 s of cloth, at 500
3.3-8.2 s, at 200 about 1-1.5 s (5.0.1, bench/bench_deformables.py; the last with Blender's own
25 fps cloth clock); the finer film buckled into more crumples, the coarser shows its facets at a
close look. Cell counts are multiples of 4, so the quarter, half and three-quarter points of every
side (where keypoints sit) are grid nodes."""

from __future__ import annotations

import math

import numpy as np
import trimesh

TARGET_VERTICES = 200
MIN_SPACING_M = 0.006
MAX_SPACING_M = 0.03
KEY_DECIMALS = 12  # nodes are rounded to this many decimals: a seam node of the front and the back is one vertex


def spacing(area_m2: float) -> float:
    """Grid spacing for a sheet of ``area_m2`` (all its faces together)."""
    return float(np.clip(math.sqrt(area_m2 / TARGET_VERTICES), MIN_SPACING_M, MAX_SPACING_M))


def cells(length_m: float, step_m: float) -> int:
    """The multiple of 4 cells nearest to cells of ``step_m`` over ``length_m``."""
    return 4 * max(1, round(length_m / (4 * step_m)))


def seam_profile(t: np.ndarray) -> np.ndarray:
    """1 at the middle of a side (t = 0), 0 at its seam (|t| = 1): a flat top that drops near the seam, like a padded film."""
    return np.clip(1.0 - np.asarray(t, float) ** 4, 0.0, 1.0)


def grid_sheet(xs: np.ndarray, ys: np.ndarray) -> trimesh.Trimesh:
    """An open flat sheet over the grid ``xs`` x ``ys`` (z = 0); vertex (i, j) is ``i * len(ys) + j``.
    The diagonals alternate cell by cell, so the sheet bends alike in every direction."""
    nx, ny = len(xs), len(ys)
    vertices = np.column_stack([np.repeat(xs, ny), np.tile(ys, nx), np.zeros(nx * ny)])
    return trimesh.Trimesh(vertices, np.asarray(grid_faces(np.arange(nx * ny).reshape(nx, ny))), process=False)


def grid_faces(grid: np.ndarray) -> list[tuple[int, int, int]]:
    """Two triangles per cell of the (n, m) grid of vertex indices, the diagonals alternating cell by
    cell."""
    faces = []
    for i in range(grid.shape[0] - 1):
        for j in range(grid.shape[1] - 1):
            a, b, c, d = grid[i, j], grid[i + 1, j], grid[i + 1, j + 1], grid[i, j + 1]
            faces += [(a, b, c), (a, c, d)] if (i + j) % 2 == 0 else [(a, b, d), (b, c, d)]
    return faces


class Pillow:
    """A closed film item: a front and a back face over a grid (``across`` x ``along``), joined
    where their half thickness is 0 (the seams), and for a stand-up pouch a floor of
    ``floor_cells`` (even) rows across the bottom row (``along[0]``) where the thickness is not 0.

    Coordinates: ``across`` is the first axis, the thickness the second (front at +), ``along``
    the third; ``axes`` says which world axis each of the three becomes."""

    def __init__(self, across: np.ndarray, along: np.ndarray, half_thickness: np.ndarray, floor_cells: int,
                 axes: tuple[int, int, int]):
        self.across, self.along, self.half, self.floor = across, along, half_thickness, floor_cells
        self.axes = axes
        nv = len(along) - 1
        # each column's loop: down the front (top to bottom), across the floor, up the back
        self.loop = ([("front", j) for j in range(nv, -1, -1)] + [("floor", k) for k in range(1, floor_cells)]
                     + [("back", j) for j in range(nv + 1)])

    def point(self, i: int, where: str, k: int) -> np.ndarray:
        """The node of column ``i`` on the front or back (row ``k``) or the floor (level ``k``)."""
        if where == "floor":
            b, c = self.half[i, 0] * (1.0 - 2.0 * k / self.floor), self.along[0]
        else:
            b, c = (1.0 if where == "front" else -1.0) * self.half[i, k], self.along[k]
        local = (self.across[i], b + 0.0, c)  # + 0.0: a seam's -0.0 becomes 0.0
        point = np.zeros(3)
        for value, axis in zip(local, self.axes):
            point[axis] = value
        return np.round(point, KEY_DECIMALS)

    def mesh(self) -> trimesh.Trimesh:
        index: dict[tuple, int] = {}
        grid = np.empty((len(self.across), len(self.loop)), int)
        for i in range(len(self.across)):
            for w, (where, k) in enumerate(self.loop):
                key = tuple(self.point(i, where, k))
                grid[i, w] = index.setdefault(key, len(index))
        faces = np.asarray([f for f in grid_faces(grid) if len(set(f)) == 3])  # a seam's collapsed corners
        mesh = trimesh.Trimesh(np.array(list(index), float), faces, process=False)
        if mesh.volume < 0:
            mesh.invert()
        return mesh
