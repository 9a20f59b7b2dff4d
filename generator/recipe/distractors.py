"""render.distractors: unlabelled things standing on the table beside the bin, where a view sees them."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

from generator.config import Config
from generator.geometry import shapes
from generator.materials import FAMILIES
from generator.recipe.bin_params import BinParams
from generator.recipe.finishes import MaterialParams, random_texture, sample_finish
from generator.recipe.rounding import round6
from generator.recipe.views import View

# things left on a table beside a bin, sizes in metres
DISTRACTOR_SIZES = {
    "box": {"length_m": (0.05, 0.25), "width_m": (0.04, 0.18), "height_m": (0.02, 0.12)},
    "cylinder": {"radius_m": (0.02, 0.06), "height_m": (0.04, 0.16)},
    "sphere": {"radius_m": (0.02, 0.06)},
    "torus": {"major_radius_m": (0.03, 0.08), "minor_radius_m": (0.008, 0.02)},
    "plate": {"radius_m": (0.06, 0.14), "height_m": (0.006, 0.02)},
}
DISTRACTOR_FAMILIES = ("plastic", "cardboard", "rubber", "metal", "wood")
DISTRACTOR_REACH_M = 0.4  # placed up to this far beyond the bin's outer wall
DISTRACTOR_GAP_M = 0.01  # clearance to the bin and between distractors
DISTRACTOR_CANDIDATES = 32  # spots tried per distractor; one without a free spot is left out


@dataclass(frozen=True)
class Distractor:
    """An unlabelled thing standing on the table beside the bin: drawn, never simulated."""
    shape: str  # a key of DISTRACTOR_SIZES
    dimensions: dict[str, float]
    position: tuple[float, float, float]  # of the mesh's centre, world frame
    yaw_rad: float  # turn about the world z axis
    material: MaterialParams

    def mesh(self) -> trimesh.Trimesh:
        """In its own frame: centred, upright along z."""
        d = self.dimensions
        if self.shape == "box":
            return shapes.box(d["length_m"], d["width_m"], d["height_m"])
        if self.shape in ("cylinder", "plate"):
            return shapes.cylinder(d["radius_m"], d["height_m"])
        if self.shape == "sphere":
            return shapes.ellipsoid(d["radius_m"], d["radius_m"], d["radius_m"])
        return shapes.torus(d["major_radius_m"], d["minor_radius_m"])


def _seen(points: np.ndarray, views: list[View]) -> np.ndarray:
    """(n, 3) world points -> whether any view's image holds each."""
    seen = np.zeros(len(points), bool)
    for view in views:
        cam = points @ view.T_cam_from_world[:3, :3].T + view.T_cam_from_world[:3, 3]
        z = np.maximum(cam[:, 2], 1e-9)
        u, v = ((cam / z[:, None]) @ view.intrinsics.K.T)[:, :2].T
        seen |= (cam[:, 2] > 0) & (u >= 0) & (u < view.intrinsics.width) & (v >= 0) & (v < view.intrinsics.height)
    return seen


def sample_distractors(config: Config, bin_params: BinParams, views: list[View],
                       rng: np.random.Generator) -> list[Distractor]:
    """render.distractors things on the table (z = 0) around the bin: outside its outer footprint,
    apart from each other, each where a view sees its top; materials as plain drawn finishes, or
    random textures with render.random_textures. All from ``rng`` in a fixed order per distractor."""
    count = int(rng.integers(config.render.distractors[0], config.render.distractors[1] + 1))
    half = np.array([bin_params.outer_length_m, bin_params.outer_width_m]) / 2  # the built-in bin stands at (0, 0)
    found: list[Distractor] = []
    placed = np.empty((0, 3))  # x, y, footprint radius
    for _ in range(count):
        shape = list(DISTRACTOR_SIZES)[int(rng.integers(len(DISTRACTOR_SIZES)))]
        dims = {key: round6(rng.uniform(lo, hi)) for key, (lo, hi) in DISTRACTOR_SIZES[shape].items()}
        family = DISTRACTOR_FAMILIES[int(rng.integers(len(DISTRACTOR_FAMILIES)))]
        material = MaterialParams(tuple(round6(c) for c in rng.uniform(0.05, 0.85, 3)), round6(rng.uniform(0.25, 0.9)),
                                  1.0 if FAMILIES[family].mirrors else 0.0)
        material = sample_finish(material, family, rng)
        if config.render.random_textures:
            material = random_texture(material, rng)
        yaw = round6(rng.uniform(0, 2 * math.pi))
        xy = rng.uniform(-1, 1, (DISTRACTOR_CANDIDATES, 2)) * (half + DISTRACTOR_REACH_M)
        mesh = Distractor(shape, dims, (0.0, 0.0, 0.0), yaw, material).mesh()
        radius = float(np.linalg.norm(mesh.vertices[:, :2], axis=1).max())  # about z: the same at any yaw
        rest_z = -float(mesh.bounds[0, 2])
        free = (np.abs(xy) > half + radius + DISTRACTOR_GAP_M).any(axis=1)  # its footprint circle clears the bin
        if len(placed):
            apart = np.linalg.norm(xy[:, None] - placed[None, :, :2], axis=2) > placed[None, :, 2] + radius + DISTRACTOR_GAP_M
            free &= apart.all(axis=1)
        free &= _seen(np.column_stack([xy, np.full(len(xy), 2 * rest_z)]), views)
        if free.any():
            x, y = xy[int(np.argmax(free))]
            found.append(Distractor(shape, dims, (round6(x), round6(y), round6(rest_z)), yaw, material))
            placed = np.vstack([placed, [x, y, radius]])
    return found
