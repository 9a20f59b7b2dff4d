"""Grasp candidates of one object mesh in its object frame, sampled with a generator seeded by
the mesh content (mesh classes also cached on disk by it, like the convex decompositions; the
caller's ``Library`` memoises them in memory)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, cKDTree

from generator.geometry import meshes
from generator.grasps import models

MODEL_VERSION = 3  # part of the cache key: bump when sampling or the models change
CONTACT_PATCH_M = 0.001  # a finger pad's contact: the surface within this of its plane
CHUNK_PAIRS = 400_000  # (frame, face) pairs handled at once by close_jaw
OVERLAP_M2 = 1e-10  # the pads' contact regions face each other when their projections overlap by more (10 um square)
PIECE_M2 = 1e-14  # contact pieces smaller than this across the closing axis carry nothing
DISTINCT_MOMENTS = 1e-3  # principal moments closer than this (relative) share their axes' plane
DIGITS = 9  # candidates are rounded once, so cached and fresh ones are the same numbers


@dataclass(frozen=True)
class SamplingSettings:
    """What the candidates depend on (a subset of GraspsConfig)."""

    suction_candidates: int
    suction_radius_m: float
    suction_seal_tolerance_m: float
    suction_rim_points: int
    jaw_pairs: int
    jaw_approaches: int
    jaw_friction: float
    jaw_min_opening_m: float
    jaw_max_opening_m: float
    jaw_clearance_m: float
    jaw_finger_width_m: float
    jaw_finger_thickness_m: float
    jaw_finger_length_m: float
    jaw_depth_m: float

    @classmethod
    def from_config(cls, cfg) -> "SamplingSettings":
        return cls(**{name: getattr(cfg, name) for name in cls.__dataclass_fields__})


@dataclass(frozen=True)
class ObjectGrasps:
    """Object-frame candidates that pass their geometric model (read-only arrays)."""

    suction_points: np.ndarray  # (S, 3) contacts
    suction_normals: np.ndarray  # (S, 3) outward normals; the cup approaches along -normal
    suction_deviation: np.ndarray  # (S,) rim deviation in metres (<= the seal tolerance)
    jaw_centres: np.ndarray  # (J, 3) midpoint of the contacts
    jaw_rotations: np.ndarray  # (J, 3, 3) columns: approach, closing axis, approach x closing
    jaw_contacts: np.ndarray  # (J, 2, 3)
    jaw_widths: np.ndarray  # (J,) pad separation (the contacts lie on one closing line within it)
    jaw_min_friction: np.ndarray  # (J,)

    def to_dict(self) -> dict:
        return {name: np.round(getattr(self, name), DIGITS).tolist() for name in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, data: dict) -> "ObjectGrasps":
        shapes = {"suction_points": (-1, 3), "suction_normals": (-1, 3), "suction_deviation": (-1,),
                  "jaw_centres": (-1, 3), "jaw_rotations": (-1, 3, 3), "jaw_contacts": (-1, 2, 3),
                  "jaw_widths": (-1,), "jaw_min_friction": (-1,)}
        arrays = {}
        for name, shape in shapes.items():
            array = np.asarray(data[name], float).reshape(shape)
            array.setflags(write=False)
            arrays[name] = array
        return cls(**arrays)


def _surface_samples(mesh: trimesh.Trimesh, count: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Area-uniform points with their face normals and faces."""
    areas = mesh.area_faces
    faces = rng.choice(len(areas), size=count, p=areas / areas.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    corners = mesh.triangles[faces]
    points = corners[:, 0] + u[:, None] * (corners[:, 1] - corners[:, 0]) + v[:, None] * (corners[:, 2] - corners[:, 0])
    return points, mesh.face_normals[faces], faces


def _suction(mesh: trimesh.Trimesh, s: SamplingSettings, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    points, normals, _ = _surface_samples(mesh, s.suction_candidates, rng)
    deviation = models.rim_deviation(mesh, points, normals, s.suction_radius_m, s.suction_rim_points)
    sealed = deviation <= s.suction_seal_tolerance_m
    return points[sealed], normals[sealed], deviation[sealed]


def _wide_facets(mesh: trimesh.Trimesh, width: float) -> np.ndarray:
    """Per face whether it lies on a flat facet (coplanar neighbours, trimesh's facets) at least
    ``width`` across in every direction: its oriented bounding rectangle's shorter side."""
    wide = np.zeros(len(mesh.faces), bool)
    if not len(mesh.facets):
        return wide
    # a convex region's width is at most 2 area / diameter (and its diameter at least its largest
    # extent along x, y or z): only the facets this leaves are measured
    facet = np.repeat(np.arange(len(mesh.facets)), [len(f) for f in mesh.facets])
    corners = mesh.triangles[np.concatenate(mesh.facets)]
    low, high = np.full((len(mesh.facets), 3), np.inf), np.full((len(mesh.facets), 3), -np.inf)
    np.minimum.at(low, facet, corners.min(axis=1))
    np.maximum.at(high, facet, corners.max(axis=1))
    for k in np.flatnonzero(2 * mesh.facets_area >= width * (high - low).max(axis=1)):
        corners = mesh.vertices[np.unique(mesh.faces[mesh.facets[k]])]
        t1, t2 = models.tangent_basis(mesh.facets_normal[k])
        _, extents = trimesh.bounds.oriented_bounds_2D(np.stack([corners @ t1[0], corners @ t2[0]], axis=1))
        wide[mesh.facets[k]] = float(extents.min()) >= width
    return wide


def _first_solid(mesh: trimesh.Trimesh, points: np.ndarray, directions: np.ndarray):
    """Where the line through each point along its direction first enters the mesh and leaves
    it again (a wall of a bowl, the whole of a convex object); rows without such a segment are
    dropped. Returns (rows, entry, exit)."""
    reach = 2.0 * float(np.linalg.norm(mesh.extents))
    origins = points - reach * directions
    t, faces = models.ray_first_hits(mesh.triangles, origins, directions)
    rows = np.flatnonzero((faces[:, 1] >= 0) & (t[:, 1] - t[:, 0] > 1e-6))
    at = origins[rows, None] + t[rows, :, None] * directions[rows, None]
    return rows, at[:, 0], at[:, 1]


@dataclass(frozen=True)
class JawClosure:
    """The jaw closed at given frames (object frame, one row per frame)."""

    centres: np.ndarray  # (G, 3) gripper origin: between the finger pads, on the frame's closing line
    contacts: np.ndarray  # (G, 2, 3) on one line along the closing axis, in the pads' overlap
    widths: np.ndarray  # (G,) pad separation (the contacts are at most this far apart)
    min_friction: np.ndarray  # (G,) inf where no overlapping pad contacts lie within the cone
    kept: np.ndarray  # (G,) force closure, nothing where a finger would be, within the opening


def _near_pairs(mesh: trimesh.Trimesh, origins: np.ndarray, frames: np.ndarray, half_width: float,
                reach: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The (grasp, face) pairs, sorted, whose face may meet the palm side's prism (|closing| <=
    reach, |third| <= half_width, any approach coordinate), which holds every box the closing
    looks at: a slab test of each face's bounding sphere, so the exact tests below run on a few
    faces per grasp instead of all of them."""
    corners = np.asarray(mesh.triangles)
    centres = corners.mean(axis=1)
    radii = np.linalg.norm(corners - centres[:, None], axis=2).max(axis=1) + 1e-9  # rounding margin
    near = np.ones((len(origins), len(centres)), bool)
    for axis, half in ((1, reach), (2, np.full(len(origins), half_width))):
        offset = centres @ frames[:, axis].T - np.einsum("ij,ij->i", origins, frames[:, axis])  # (F, G)
        near &= (np.abs(offset) <= half + radii[:, None]).T
    return np.nonzero(near)


def _face_ranges(corners: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """(P,) smallest and largest grasp coordinate ``axis`` of each pair's face corners (P, 3, 3)."""
    c = [corners[:, k, axis] for k in range(3)]
    return np.minimum(np.minimum(c[0], c[1]), c[2]), np.maximum(np.maximum(c[0], c[1]), c[2])


def _in_box(grasp: np.ndarray, ranges: dict, bounds: list[tuple[int, np.ndarray, np.ndarray]]):
    """Per pair whether its face's bounding box meets a per-grasp box, ``bounds``: (axis, low (G,),
    high (G,)) in grasp coordinates, and whether it crosses a side; ``ranges``: axis -> _face_ranges."""
    meets, crosses = np.ones(len(grasp), bool), np.zeros(len(grasp), bool)
    for axis, low, high in bounds:
        lo, hi = ranges[axis]
        meets &= (lo <= high[grasp]) & (hi >= low[grasp])
        crosses |= (lo < low[grasp]) | (hi > high[grasp])
    return meets, crosses


def _clip(corners: np.ndarray, grasp: np.ndarray, bounds: list[tuple[int, np.ndarray, np.ndarray]]):
    """The parts of triangles (``corners`` (N, 3, 3), ``grasp`` (N,) their grasps) inside their
    grasp's box: (points, counts)."""
    points, counts = corners, np.full(len(corners), 3)
    for axis, low, high in bounds:
        for sign, limit in ((1.0, high), (-1.0, -low)):
            points, counts = models.clip_polygons(points, counts, sign * points[..., axis] - limit[grasp, None])
    return points, counts


def _pieces(corners: np.ndarray, grasp: np.ndarray, rows: np.ndarray, crossing: np.ndarray,
            bounds: list[tuple[int, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """The parts of the pairs ``rows``' triangles inside their grasp's box (_in_box): (points,
    counts); only those ``crossing`` a side are clipped."""
    cut = rows[crossing]
    points, counts = _clip(corners[cut], grasp[cut], bounds)
    out = np.zeros((len(rows), max(3, points.shape[1]), 3))
    out[~crossing, :3] = corners[rows[~crossing]]
    out[crossing, :points.shape[1]] = points
    all_counts = np.full(len(rows), 3)
    all_counts[crossing] = counts
    return out, all_counts


def _range(values: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per piece the smallest and largest value over its vertices (inf, -inf for an empty one)."""
    present = np.arange(values.shape[1])[None] < counts[:, None]
    return np.where(present, values, np.inf).min(axis=1), np.where(present, values, -np.inf).max(axis=1)


def close_jaw(mesh: trimesh.Trimesh, origins: np.ndarray, approach: np.ndarray, closing: np.ndarray,
              s: SamplingSettings, windows: np.ndarray | None = None) -> JawClosure:
    """The jaw closed at each frame (_close), in chunks of frames that bound the (frame, face)
    arrays; ``windows``: how far from the origin along the closing axis the open jaw takes in
    material (default: the full opening less the clearance)."""
    if windows is None:
        windows = np.full(len(origins), s.jaw_max_opening_m / 2 - s.jaw_clearance_m)
    step = max(1, CHUNK_PAIRS // max(1, len(mesh.faces)))
    parts = [_close(mesh, origins[k:k + step], approach[k:k + step], closing[k:k + step], s, windows[k:k + step])
             for k in range(0, len(origins), step)] or [_close(mesh, origins, approach, closing, s, windows)]
    return JawClosure(*(np.concatenate([getattr(p, name) for p in parts]) for name in JawClosure.__dataclass_fields__))


def _close(mesh: trimesh.Trimesh, origins: np.ndarray, approach: np.ndarray, closing: np.ndarray,
           s: SamplingSettings, window: np.ndarray) -> JawClosure:
    """Close the jaw on the mesh at each frame (origin on the closing line, unit approach and
    closing axes), exactly on its triangles (docs/labels.md, "Parallel jaw"):

    1. the palm side: the object's nearest point to the palm under the open jaw (across the
       finger width, within the opening plus the fingers) places the fingertips ``jaw_depth_m``
       past it;
    2. the fingers sweep a box (their length along the approach, their width across); they stop
       at the smallest and largest closing coordinate of the surface in the box within the open
       jaw's window. Material beyond a pad where the finger and its clearance would be blocks;
    3. each pad bears on the pieces of surface within CONTACT_PATCH_M of its plane that face it;
       force closure and min_friction as _squeeze finds them on those pieces."""
    third = np.cross(approach, closing)
    frames = np.stack([approach, closing, third], axis=1)  # rows: grasp coordinates x, y, z
    axes_t = frames.transpose(0, 2, 1)
    local = (np.asarray(mesh.vertices)[None] - origins[:, None]) @ axes_t  # (G, V, 3)
    normals = np.asarray(mesh.face_normals)[None] @ axes_t  # (G, F, 3)
    faces, size = np.asarray(mesh.faces), len(origins)
    half_width = np.full(size, s.jaw_finger_width_m / 2)
    finger = s.jaw_clearance_m + s.jaw_finger_thickness_m
    reach = window + finger  # the open fingers' outer faces
    near_g, near_f = _near_pairs(mesh, origins, frames, s.jaw_finger_width_m / 2, reach)
    corners = local[near_g[:, None], faces[near_f]]  # (P, 3, 3)
    ranges = {axis: _face_ranges(corners, axis) for axis in range(3)}
    # 1. the palm side: the least approach coordinate of the triangles in the prism; a triangle
    # crossing its sides is clipped only where its corners reach below those wholly inside
    palm = [(2, -half_width, half_width), (1, -reach, reach)]
    meets, crosses = _in_box(near_g, ranges, palm)
    top = np.full(size, np.inf)
    inside = np.flatnonzero(meets & ~crosses)
    np.minimum.at(top, near_g[inside], ranges[0][0][inside])
    cut = np.flatnonzero(meets & crosses & (ranges[0][0] < top[near_g]))
    points, counts = _clip(corners[cut], near_g[cut], palm)
    np.minimum.at(top, near_g[cut], _range(points[..., 0], counts)[0])
    depth = np.where(np.isfinite(top), top, 0.0) + s.jaw_depth_m - s.jaw_finger_length_m / 2  # the origin's
    # 2. the sweep: each piece's closing interval [low, high] (a convex piece covers all of it)
    half_length = np.full(size, s.jaw_finger_length_m / 2)
    sweep = [(0, depth - half_length, depth + half_length), (2, -half_width, half_width)]
    meets, crosses = _in_box(near_g, ranges, sweep)
    # the triangles wholly inside bound the pads; a triangle counts only where its corners reach
    # within a contact patch of those bounds (else it is neither an extreme, nor beyond a pad, nor
    # on one), so only those are kept, and only those crossing a side clipped
    lo_y, hi_y = ranges[1]
    whole = meets & ~crosses & (lo_y <= window[near_g]) & (hi_y >= -window[near_g])
    inner_lo, inner_hi = np.full(size, np.inf), np.full(size, -np.inf)
    np.minimum.at(inner_lo, near_g[whole], np.maximum(lo_y[whole], -window[near_g[whole]]))
    np.maximum.at(inner_hi, near_g[whole], np.minimum(hi_y[whole], window[near_g[whole]]))
    margin = CONTACT_PATCH_M + 1e-9  # and rounding
    between = (lo_y > inner_lo[near_g] + margin) & (hi_y < inner_hi[near_g] - margin)
    rows = np.flatnonzero(meets & ~between)
    points, counts = _pieces(corners, near_g, rows, crosses[rows], sweep)
    low, high = _range(points[..., 1], counts)
    g, face = near_g[rows], near_f[rows]
    seen = (counts > 0) & (low <= window[g]) & (high >= -window[g])
    y_lo, y_hi = np.full(size, np.inf), np.full(size, -np.inf)
    np.minimum.at(y_lo, g[seen], np.maximum(low[seen], -window[g[seen]]))
    np.maximum.at(y_hi, g[seen], np.minimum(high[seen], window[g[seen]]))
    touched = np.isfinite(y_lo) & np.isfinite(top)
    y_lo, y_hi = np.where(touched, y_lo, 0.0), np.where(touched, y_hi, 0.0)  # the others are dropped
    eps = 1e-9  # metres: rounding, far below any pad or clearance
    beyond = (counts > 0) & (((high > y_hi[g] + eps) & (low <= y_hi[g] + finger))
                             | ((low < y_lo[g] - eps) & (high >= y_lo[g] - finger)))
    blocked = np.zeros(size, bool)
    blocked[g[beyond]] = True
    # 3. the pad contacts: pieces in each pad's patch facing it within the friction cone (no
    # other pair could be force closure), their projections along the closing axis
    facing = normals[g, face, 1]  # n . d: the far pad (at y_hi) pushes on n . d > 0
    cone = np.cos(np.arctan(s.jaw_friction)) - 1e-12
    sides = []
    for sign, pad in ((-1.0, y_lo), (1.0, y_hi)):
        reaches = (y_hi[g] - high if sign > 0 else low - y_lo[g]) <= CONTACT_PATCH_M
        rows = np.flatnonzero(seen & touched[g] & ~blocked[g] & (sign * facing >= cone) & reaches)
        patch, n_patch = models.clip_polygons(points[rows], counts[rows],
                                              sign * (pad[g[rows], None] - points[rows][..., 1]) - CONTACT_PATCH_M)
        area = models.polygon_areas(patch[..., [0, 2]], n_patch)
        solid = np.abs(area) > PIECE_M2
        rows, patch, n_patch = rows[solid], patch[solid], n_patch[solid]
        sides.append((rows, patch, n_patch, np.arccos(np.clip(sign * facing[rows], -1.0, 1.0))))
    sides = [(g[rows], patch, n_patch, angle, normals[g[rows], face[rows]],
              np.einsum("ij,ij->i", normals[g[rows], face[rows]], local[g[rows], faces[face[rows], 0]]))
             for rows, patch, n_patch, angle in sides]
    min_friction, contacts = np.full(size, np.inf), np.zeros((size, 2, 3))
    for k, (angle, lo_point, hi_point) in _squeeze(*sides, np.arctan(s.jaw_friction)).items():
        min_friction[k] = np.tan(angle)
        contacts[k] = origins[k] + np.stack([lo_point, hi_point]) @ frames[k]
    width = y_hi - y_lo
    kept = (touched & ~blocked & (width > 0) & (min_friction <= s.jaw_friction) & (width >= s.jaw_min_opening_m)
            & (width + 2 * s.jaw_clearance_m <= s.jaw_max_opening_m))
    centres = origins + approach * depth[:, None] + closing * ((y_hi + y_lo) / 2)[:, None]
    return JawClosure(centres, contacts, width, min_friction, kept)


def _hull(points: np.ndarray) -> np.ndarray:
    """The convex hull's corners of 2D points, counter-clockwise."""
    return points[ConvexHull(points).vertices]


def _squeeze(lo: tuple, hi: tuple, cone: float) -> dict[int, tuple[float, np.ndarray, np.ndarray]]:
    """Force closure of flat pads on their contact pieces (per side: grasp of each piece sorted,
    pieces (P, M, 3) and counts in grasp coordinates, angle between the inward normal and the
    squeeze, normal and plane offset in grasp coordinates). A pad's net push acts anywhere in the
    convex hull of the pieces it bears on, so the two pushes line up along the closing axis when
    the hulls' projections overlap; a piece bears only if the friction covers its angle. Per grasp
    the smallest angle at which the hulls of the pieces within it overlap (found by bisection over
    the pieces' angles, up to ``cone``), with the surface points of each side nearest the centre
    of that overlap: grasp -> (angle, lo contact, hi contact)."""
    split = [[np.split(part, np.searchsorted(side[0], np.unique(side[0]))[1:]) for part in side[1:]]
             + [np.unique(side[0])] for side in (lo, hi)]
    index = [dict(zip(side[-1].tolist(), range(len(side[-1])))) for side in split]
    both = sorted(set(index[0]) & set(index[1]))

    def pieces(side: int, grasp: int, angle: float):
        patch, counts, angles, normals, offsets = (part[index[side][grasp]] for part in split[side][:5])
        use = angles <= angle
        return patch[use], counts[use], normals[use], offsets[use]

    known = {}

    def hull(side: int, grasp: int, angle: float) -> np.ndarray:
        """The hull of a side's pieces within the angle, kept: the bisection meets the same sets again."""
        patch, counts, *_ = pieces(side, grasp, angle)
        key = (side, grasp, len(counts))  # the set grows with the angle: its size names it
        if key not in known:
            present = np.arange(patch.shape[1])[None] < counts[:, None]
            known[key] = _hull(patch[present][:, [0, 2]]) if len(counts) else np.zeros((0, 2))
        return known[key]

    def overlaps(grasps: list[int], angles: list[float]) -> list:
        """Per grasp the centre of the hulls' overlap at its angle, or None."""
        hulls = [[hull(side, k, a) for side in (0, 1)] for k, a in zip(grasps, angles)]
        width = max([3] + [len(h) for pair in hulls for h in pair])
        packed = [np.zeros((len(grasps), width, 2)) for _ in (0, 1)]
        counts = [np.zeros(len(grasps), int) for _ in (0, 1)]
        for row, pair in enumerate(hulls):
            for side in (0, 1):
                packed[side][row, :len(pair[side])], counts[side][row] = pair[side], len(pair[side])
        common, n = models.convex_overlap(packed[0], counts[0], packed[1], counts[1])
        area = np.abs(models.polygon_areas(common, n))
        present = (np.arange(common.shape[1])[None] < n[:, None])[..., None]
        centre = (common * present).sum(axis=1) / np.maximum(n, 1)[:, None]  # inside the convex overlap
        return [centre[row] if area[row] > OVERLAP_M2 and min(counts[0][row], counts[1][row]) else None
                for row in range(len(grasps))]

    result = _two_point(lo, hi)
    both = [k for k in both if k not in result]
    # no rung below the larger of the two sides' best angles can hold
    ladders = {k: np.unique(np.concatenate([split[0][2][index[0][k]], split[1][2][index[1][k]]])) for k in both}
    ladders = {k: ladder[(ladder <= cone + 1e-12)
                         & (ladder >= max(split[0][2][index[0][k]].min(), split[1][2][index[1][k]].min()))]
               for k, ladder in ladders.items()}
    both = [k for k in both if len(ladders[k])]
    found = dict(zip(both, overlaps(both, [ladders[k][-1] for k in both])))
    # bisection: ladders[k][high] is known to hold, the rungs below low not to
    low = {k: 0 for k in both if found[k] is not None}
    high = {k: len(ladders[k]) - 1 for k in low}
    while any(low[k] < high[k] for k in low):
        open_ = [k for k in low if low[k] < high[k]]
        middle = {k: (low[k] + high[k]) // 2 for k in open_}
        for k, centre in zip(open_, overlaps(open_, [ladders[k][middle[k]] for k in open_])):
            if centre is None:
                low[k] = middle[k] + 1
            else:
                high[k], found[k] = middle[k], centre
    for k in high:
        angle = float(ladders[k][high[k]])
        ends = [_nearest_on_pieces(found[k], *pieces(side, k, angle)) for side in (0, 1)]
        result[k] = (angle, *ends)
    return result


def _two_point(lo: tuple, hi: tuple) -> dict[int, tuple[float, np.ndarray, np.ndarray]]:
    """The common case of _squeeze, without hulls: at the larger of the two sides' best angles
    (no smaller one can hold), a pair of pieces, one per side, whose own projections overlap; the
    contacts are then on one closing line through the centre of that overlap."""
    best = []
    for grasp, _, _, angles, *_ in (lo, hi):
        least = np.full(int(max(lo[0].max(initial=-1), hi[0].max(initial=-1))) + 1, np.inf)
        np.minimum.at(least, grasp, angles)
        best.append(least)
    need = np.maximum(*best)
    use = [np.flatnonzero(side[3] <= need[side[0]] + 1e-15) for side in (lo, hi)]
    pair_lo, pair_hi = _same_grasp_pairs(lo[0][use[0]], hi[0][use[1]])
    pair_lo, pair_hi = use[0][pair_lo], use[1][pair_hi]
    common, n = models.convex_overlap(lo[1][pair_lo][..., [0, 2]], lo[2][pair_lo], hi[1][pair_hi][..., [0, 2]],
                                      hi[2][pair_hi])
    holds = np.flatnonzero(np.abs(models.polygon_areas(common, n)) > OVERLAP_M2)
    grasps, first = np.unique(lo[0][pair_lo[holds]], return_index=True)  # the first pair in face order
    rows = holds[first]
    present = (np.arange(common.shape[1])[None] < n[rows, None])[..., None]
    centre = (common[rows] * present).sum(axis=1) / n[rows, None]  # inside both pieces
    ends = []
    for side, pick in ((lo, pair_lo[rows]), (hi, pair_hi[rows])):
        normal, offset = side[4][pick], side[5][pick]
        y = (offset - normal[:, 0] * centre[:, 0] - normal[:, 2] * centre[:, 1]) / normal[:, 1]
        ends.append(np.stack([centre[:, 0], y, centre[:, 1]], axis=1))
    return {int(k): (float(need[k]), ends[0][j], ends[1][j]) for j, k in enumerate(grasps)}


def _same_grasp_pairs(lo_grasp: np.ndarray, hi_grasp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every (lo, hi) index pair of the same grasp; both inputs sorted by grasp."""
    partners = np.searchsorted(hi_grasp, lo_grasp, "right") - np.searchsorted(hi_grasp, lo_grasp, "left")
    pair_lo = np.repeat(np.arange(len(lo_grasp)), partners)
    first = np.repeat(np.cumsum(partners) - partners, partners)
    pair_hi = np.searchsorted(hi_grasp, lo_grasp[pair_lo], "left") + np.arange(len(pair_lo)) - first
    return pair_lo, pair_hi


def _nearest_on_pieces(centre: np.ndarray, patch: np.ndarray, counts: np.ndarray, normals: np.ndarray,
                       offsets: np.ndarray) -> np.ndarray:
    """The point of the pieces (their projections across the closing axis) nearest ``centre``,
    lifted onto its piece's plane (the first such piece): grasp coordinates."""
    corners = patch[..., [0, 2]]  # (P, M, 2)
    valid = np.arange(corners.shape[1])[None] < counts[:, None]
    edge = models.successors(corners, counts) - corners
    t = np.clip(np.einsum("pij,pij->pi", centre - corners, edge)
                / np.maximum(np.einsum("pij,pij->pi", edge, edge), 1e-30), 0.0, 1.0)
    on_edge = corners + t[..., None] * edge
    cross = edge[..., 0] * (centre[1] - corners[..., 1]) - edge[..., 1] * (centre[0] - corners[..., 0])
    turn = np.sign(models.polygon_areas(corners, counts))
    inside = np.all(~valid | (cross * turn[:, None] >= 0), axis=1)
    distances = np.where(valid, np.linalg.norm(on_edge - centre, axis=2), np.inf)
    nearest = np.argmin(distances, axis=1)
    gap = np.where(inside, 0.0, distances[np.arange(len(corners)), nearest])
    piece = int(np.argmin(gap))
    x, z = centre if inside[piece] else on_edge[piece, nearest[piece]]
    n, off = normals[piece], offsets[piece]
    return np.array([x, (off - n[0] * x - n[2] * z) / n[1], z])


def _jaw(mesh: trimesh.Trimesh, s: SamplingSettings, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Closing axes from antipodal lines through the object (their first solid segment), each
    with ``jaw_approaches`` approach directions around it, the jaw closed there (close_jaw)."""
    points, normals, faces = _surface_samples(mesh, s.jaw_pairs, rng)
    # Closing axes inside the friction cone around the inward normal (antipodal sampling), half
    # of them along the normal itself, and all of them on a flat facet wider than a finger: there
    # a flat pad bears on a tilted face along one edge, the opposite pad along the other edge, a
    # couple beyond a few degrees of tilt (and a smaller tilt only asks for more friction).
    t1, t2 = models.tangent_basis(normals)
    tilt = np.where(rng.random(len(points)) < 0.5, 0.0, np.arctan(s.jaw_friction * np.sqrt(rng.random(len(points)))))
    flat = _wide_facets(mesh, s.jaw_finger_width_m)
    tilt[flat[faces]] = 0.0
    turn = 2 * np.pi * rng.random(len(points))
    axes = (-normals * np.cos(tilt)[:, None]
            + np.sin(tilt)[:, None] * (np.cos(turn)[:, None] * t1 + np.sin(turn)[:, None] * t2))
    rows, c1, c2 = _first_solid(mesh, points, axes)
    closing = axes[rows]
    u, v = models.tangent_basis(closing)
    phase = 2 * np.pi * rng.random(len(closing))
    # Every other axis has its approaches in phase with the object's most distinct principal axis
    # where that lies across the closing axis: a mug's, bowl's or can's axis, over a wall or across
    # the body, the narrow range of directions in which fingers fit beside a thin wall, which
    # random phases miss. On a shape with such flat facets whose other two principal moments
    # differ (a box), the other axes take those two principal axes in turn: a box rests on a face,
    # so one of its edges is about vertical in the bin, which random phases miss by up to half the
    # step between approaches. Elsewhere they keep random phases (a can's or a bottle's radial
    # axes are any pair; a fruit rests in any pose).
    moments = np.asarray(mesh.principal_inertia_components)
    spread = [min(abs(moments[i] - moments[j]) for j in range(3) if j != i) for i in range(3)]
    first = int(np.argmax(spread))
    others = [i for i in range(3) if i != first]
    distinct = flat.any() and abs(moments[others[0]] - moments[others[1]]) > DISTINCT_MOMENTS * moments[others].mean()
    turn = np.arange(len(closing))
    axis = np.asarray(mesh.principal_inertia_vectors)[np.where(turn % 2 == 0, first,
                                                               np.where(turn % 4 == 1, others[0], others[1]))]
    across = np.stack([np.einsum("ij,ij->i", u, axis), np.einsum("ij,ij->i", v, axis)], axis=1)
    aligned = ((turn % 2 == 0) | distinct) & (np.linalg.norm(across, axis=1) > 0.5)
    phase = np.where(aligned, np.arctan2(across[:, 1], across[:, 0]), phase)
    angles = (phase[:, None] + 2 * np.pi * np.arange(s.jaw_approaches)[None, :] / s.jaw_approaches).ravel()
    closing = np.repeat(closing, s.jaw_approaches, axis=0)
    approach = np.cos(angles)[:, None] * np.repeat(u, s.jaw_approaches, axis=0) + \
        np.sin(angles)[:, None] * np.repeat(v, s.jaw_approaches, axis=0)
    origins = np.repeat((c1 + c2) / 2, s.jaw_approaches, axis=0)
    closed = close_jaw(mesh, origins, approach, closing, s)
    # Where the fully opened jaw fails, it is opened just past the sampled segment (a wall of a
    # mug or bowl, with the far side of the object inside the full opening).
    snug = np.repeat(np.linalg.norm(c2 - c1, axis=1) / 2, s.jaw_approaches) + s.jaw_clearance_m
    rows = np.flatnonzero(~closed.kept & (snug < s.jaw_max_opening_m / 2 - s.jaw_clearance_m))
    tight = close_jaw(mesh, origins[rows], approach[rows], closing[rows], s, snug[rows])
    for name in JawClosure.__dataclass_fields__:
        getattr(closed, name)[rows[tight.kept]] = getattr(tight, name)[tight.kept]
    keep = closed.kept
    rotations = np.stack([approach, closing, np.cross(approach, closing)], axis=-1)
    return (closed.centres[keep], rotations[keep], closed.contacts[keep], closed.widths[keep],
            closed.min_friction[keep])


def sample_grasps(mesh: trimesh.Trimesh, settings: SamplingSettings, seed: int) -> ObjectGrasps:
    rng = np.random.default_rng(seed)
    suction = _suction(mesh, settings, rng)
    jaw = _jaw(mesh, settings, rng)
    raw = dict(zip(ObjectGrasps.__dataclass_fields__, (*suction, *jaw)))
    return ObjectGrasps.from_dict({k: np.round(np.asarray(v, float), DIGITS).tolist() for k, v in raw.items()})


def _key(digest: str, settings: SamplingSettings) -> str:
    text = json.dumps({"mesh": digest, "settings": settings.__dict__, "version": MODEL_VERSION}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def object_grasps(mesh: trimesh.Trimesh, settings: SamplingSettings, on_disk: bool) -> ObjectGrasps:
    """The candidates of a mesh (object frame), a function of its content and the settings;
    ``on_disk``: read from and kept in the user cache (mesh classes, whose meshes recur across scenes)."""
    key = _key(meshes.mesh_digest(mesh), settings)
    found = meshes.cached_json("grasps", key) if on_disk else None
    if found is not None:
        return ObjectGrasps.from_dict(found)
    grasps = sample_grasps(mesh, settings, int(key[:15], 16))
    if on_disk:
        meshes.store_json("grasps", key, grasps.to_dict())
    return grasps


TAUT_AREA_RATIO = 0.9  # film under a cup seals only where its triangles keep this share of their rest area


def sheet_grasps(sheet: trimesh.Trimesh, rest: trimesh.Trimesh, settings: SamplingSettings) -> ObjectGrasps:
    """Suction candidates on a deformable's settled sheet (world frame), sampled with a generator
    seeded by the sheet's content: a cup seals where the rim meets the deformed surface within the
    seal tolerance (it is flat enough there) and where the film under the cup is taut, its
    triangles within the cup's radius stretched to at least TAUT_AREA_RATIO of their rest area on
    average (slack, crumpled film folds into the cup and leaks). An open sheet (a cloth) has no
    outside: its normals are turned upwards, the side a cup reaches from. No jaw candidates: a
    pinch on a sheet is not modelled (docs/labels.md, "Deformable items")."""
    key = _key(meshes.mesh_digest(sheet), settings)
    rng = np.random.default_rng(int(key[:15], 16))
    points, normals, faces = _surface_samples(sheet, settings.suction_candidates, rng)
    if not sheet.is_watertight:
        normals = np.where(normals[:, 2:3] < 0, -normals, normals)
    deviation = models.rim_deviation(sheet, points, normals, settings.suction_radius_m, settings.suction_rim_points)
    ratio = sheet.area_faces / np.maximum(rest.area_faces, 1e-18)
    near = cKDTree(sheet.triangles_center).query_ball_point(points, settings.suction_radius_m)
    taut = np.array([float(np.mean(ratio[f])) if f else ratio[k] for f, k in zip(near, faces)]) >= TAUT_AREA_RATIO
    sealed = (deviation <= settings.suction_seal_tolerance_m) & taut
    jaw = {"jaw_centres": np.zeros((0, 3)), "jaw_rotations": np.zeros((0, 3, 3)), "jaw_contacts": np.zeros((0, 2, 3)),
           "jaw_widths": np.zeros(0), "jaw_min_friction": np.zeros(0)}
    raw = {"suction_points": points[sealed], "suction_normals": normals[sealed],
           "suction_deviation": deviation[sealed], **jaw}
    return ObjectGrasps.from_dict({k: np.round(np.asarray(v, float), DIGITS).tolist() for k, v in raw.items()})
