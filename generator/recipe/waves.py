"""Waves and where their objects spawn: which objects drop together (a fixed count of waves, or a
fill planned against the bin's free volume; deformables in waves of their own, between the rigid
ones), how they are turned (sheets lie roughly flat) and disjoint spawn boxes stacked over the floor."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from generator.library import Library
from generator.recipe.bin_params import BinParams


def random_quaternion(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """Uniform random rotation (Shoemake), as (w, x, y, z)."""
    u1, u2, u3 = rng.random(3)
    a, b = math.sqrt(1 - u1), math.sqrt(u1)
    x, y = a * math.sin(2 * math.pi * u2), a * math.cos(2 * math.pi * u2)
    z, w = b * math.sin(2 * math.pi * u3), b * math.cos(2 * math.pi * u3)
    return (w, x, y, z)


def rotation_matrix(q: tuple[float, float, float, float]) -> np.ndarray:
    """3x3 rotation of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


# A sheet (a bag, a cloth) spawns lying roughly flat, its thinnest axis up, turned about the
# vertical at random and tilted by at most this much: it drapes onto the pile instead of falling
# edge-on into a gap.
SHEET_MAX_TILT_RAD = math.radians(15.0)
CLOTH_LAYER_M = 0.004  # the fill counts an open sheet (a cloth) as its area x this (a draped, folded layer)


def sheet_quaternion(thin_axis: int, rng: np.random.Generator) -> tuple[float, float, float, float]:
    """A spawn rotation that lays a sheet roughly flat: its ``thin_axis`` (0, 1, 2: x, y, z) turned
    up (or down, a coin's toss), a random yaw and a small tilt, as (w, x, y, z)."""
    yaw, tilt_direction, tilt, flip = rng.random(4)
    lay = Rotation.identity() if thin_axis == 2 else Rotation.from_rotvec(
        [0.0, math.pi / 2, 0.0] if thin_axis == 0 else [-math.pi / 2, 0.0, 0.0])
    if flip < 0.5:
        lay = Rotation.from_rotvec([math.pi, 0.0, 0.0]) * lay
    direction = 2 * math.pi * tilt_direction
    tilted = Rotation.from_rotvec(SHEET_MAX_TILT_RAD * tilt * np.array([math.cos(direction), math.sin(direction), 0.0]))
    x, y, z, w = (tilted * Rotation.from_rotvec([0.0, 0.0, 2 * math.pi * yaw]) * lay).as_quat()
    return (float(w), float(x), float(y), float(z))


def fill_volume(library: Library, name: str, dimensions: dict) -> float:
    """What an object takes of the fill (m^3): a rigid object's convex hull, a closed bag's rest
    volume, an open sheet's area x CLOTH_LAYER_M."""
    mesh = library.geometry(name, dimensions).mesh
    if not library.is_deformable(name):
        return float(mesh.convex_hull.volume)
    return float(mesh.volume if mesh.is_watertight else mesh.area * CLOTH_LAYER_M)


def separate_deformables(planned: list[int], deformable: list[bool]) -> list[int]:
    """Waves in which deformables drop on their own: each planned wave's rigid objects, then its
    deformables (which drape over what those built); deformables planned with or after the last
    planned wave that has rigid objects join the wave before it, so that where rigid objects are
    planned in two waves or more, a rigid wave lands on the bags. Numbered in that order; without
    deformables, the planned waves as they were."""
    last = max((wave for wave, d in zip(planned, deformable) if not d), default=0)
    slots = [(last - 1 if d and wave >= last > 0 else wave, d) for wave, d in zip(planned, deformable)]
    index = {slot: k for k, slot in enumerate(sorted(set(slots)))}
    return [index[slot] for slot in slots]


def split_waves(count: int, waves: int) -> list[int]:
    """objects.waves: ``count`` objects in that many waves of (nearly) equal size, in order."""
    waves = min(waves, count)
    return [i * waves // count for i in range(count)]


# Fill: the share of a pile's bulk volume its objects' convex hulls take (measured on dropped
# piles of the default classes, 0.61-0.70, bench/RESULTS.md), and the share of the free volume
# above the pile one wave may take.
PILE_PACKING = 0.65
WAVE_SHARE = 0.5
MIN_FREE_SHARE = 0.1  # a heap can rise above the rim's plane: later waves never plan on less free volume
# Spawn boxes fill about this share of their column (spawn_offsets); a wave's column is kept
# within two bin depths, so no wave falls from high up (fast impacts need more substeps), while
# waves stay few (each takes 60-180 frames to settle, however small).
SPAWN_PACKING = 0.45
SPAWN_COLUMN_DEPTHS = 2
FILL_SPAWN_FOOTPRINT = 0.8  # fill waves land on a pile near the rim: spawned off the walls, they roll inwards


def fill_column(bin_params: BinParams) -> float:
    """Volume (m^3) of the column a fill wave spawns in: its footprint, SPAWN_COLUMN_DEPTHS bin depths high."""
    half_x, half_y = (FILL_SPAWN_FOOTPRINT * h for h in bin_params.inner_floor_half_extents())
    return 4 * half_x * half_y * SPAWN_COLUMN_DEPTHS * (bin_params.rim_z() - bin_params.floor_z())


def fill_waves(hull_volumes: list[float], box_volumes: list[float], inner_volume: float,
               column_m3: float) -> list[int]:
    """Waves for a fill: each wave's bulk (hull volume / PILE_PACKING) is at most WAVE_SHARE of the
    free volume left above the waves before it, so the pile grows to the rim, not over it; and its
    spawn boxes fit a column of ``column_m3``."""
    waves, wave, in_wave, spawn, pile = [], 0, 0.0, 0.0, 0.0
    for hull, box in zip(hull_volumes, box_volumes):
        bulk = hull / PILE_PACKING
        free = max(inner_volume - pile, MIN_FREE_SHARE * inner_volume)
        if in_wave and (in_wave + bulk > WAVE_SHARE * free or spawn + box > SPAWN_PACKING * column_m3):
            wave, pile, in_wave, spawn = wave + 1, pile + in_wave, 0.0, 0.0
        waves.append(wave)
        in_wave += bulk
        spawn += box
    return waves


SPAWN_CANDIDATES = 32
SPAWN_CLEARANCE_M = 0.002


def spawn_box(library: Library, name: str, dimensions: dict, quaternion) -> tuple[np.ndarray, np.ndarray]:
    """Extent (lo, hi) of the object's vertices in its spawn rotation, around its origin (centre of mass)."""
    vertices = library.geometry(name, dimensions).mesh.vertices @ rotation_matrix(quaternion).T
    return vertices.min(axis=0), vertices.max(axis=0)


def spawn_offsets(boxes: list[tuple[np.ndarray, np.ndarray]], half_x: float, half_y: float, gap: float,
                  rng: np.random.Generator) -> list[tuple[float, float, float]]:
    """Spawn offsets for objects whose rotated vertices span the boxes (lo, hi) around their origin:
    disjoint boxes over the floor footprint, stacked bottom-up. Each box goes to the lowest of
    SPAWN_CANDIDATES random spots (x, y) at the height where it clears the boxes placed before it;
    largest first. A dense heap, so a wave falls from as low as it can (slow impacts settle sooner
    and need fewer substeps). Disjoint boxes mean the objects do not overlap either.
    """
    order = sorted(range(len(boxes)), key=lambda i: -float(np.prod(boxes[i][1] - boxes[i][0])))
    placed_lo, placed_hi = np.empty((0, 3)), np.empty((0, 3))
    offsets: list[tuple[float, float, float] | None] = [None] * len(boxes)
    c = SPAWN_CLEARANCE_M
    for i in order:
        lo, hi = boxes[i]
        ranges = []
        for axis, half in ((0, half_x), (1, half_y)):
            low, high = -half - lo[axis], half - hi[axis]
            ranges.append((low, high) if low <= high else ((low + high) / 2,) * 2)
        xy = np.column_stack([rng.uniform(*ranges[0], SPAWN_CANDIDATES), rng.uniform(*ranges[1], SPAWN_CANDIDATES)])
        z = np.full(SPAWN_CANDIDATES, gap - lo[2])
        if len(placed_lo):
            overlaps = np.ones((SPAWN_CANDIDATES, len(placed_lo)), bool)
            for axis in (0, 1):
                overlaps &= (xy[:, axis, None] + lo[axis] < placed_hi[None, :, axis] + c) & \
                            (xy[:, axis, None] + hi[axis] > placed_lo[None, :, axis] - c)
            rest = np.where(overlaps, placed_hi[None, :, 2] + c - lo[2], -np.inf)
            z = np.maximum(z, rest.max(axis=1))
        k = int(np.argmin(z))
        offset = np.round([xy[k, 0], xy[k, 1], z[k]], 9)
        offsets[i] = tuple(float(v) for v in offset)
        placed_lo = np.vstack([placed_lo, offset + lo])
        placed_hi = np.vstack([placed_hi, offset + hi])
    return offsets  # type: ignore[return-value]


def wave_offsets(bin_params: BinParams, boxes: list, spawn_gap: float, fill: bool,
                 rng: np.random.Generator) -> list[tuple[float, float, float]]:
    """Spawn offsets of one wave's objects: x, y in world, z above the wave's spawn base."""
    half_x, half_y = (h * (FILL_SPAWN_FOOTPRINT if fill else 1.0) for h in bin_params.inner_floor_half_extents())
    cx, cy = bin_params.centre_xy()
    return [(round(x + cx, 9), round(y + cy, 9), z) for x, y, z in spawn_offsets(boxes, half_x, half_y, spawn_gap, rng)]
