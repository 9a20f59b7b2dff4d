"""Superquadrics (docs/labels.md, "Superquadrics"), pure numpy: inside-outside function, radial distance, volume,
surface meshes and near-uniform samples, and the canonical form that gives one shape one label.

A superquadric is ``Superquadric(eps1, eps2, scale=(a_x, a_y, a_z), R, t)``: the shape
``F(p) = ((x/a_x)^(2/eps2) + (y/a_y)^(2/eps2))^(eps2/eps1) + (z/a_z)^(2/eps1) = 1`` in its own frame,
placed by ``R`` (3x3) and ``t`` (3) into the parent frame (object or camera).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.special import beta

from generator.geometry.shapes import capped_ring_mesh

EPS_RANGE = (0.1, 2.0)  # canonical labels keep both exponents here
SIMILAR_REL_TOL = 0.02  # scales (or exponents) this close count as equal for the similarity rules


@dataclass(frozen=True)
class Superquadric:
    eps1: float
    eps2: float
    scale: tuple[float, float, float]
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def local(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points, float) - self.t) @ np.asarray(self.R)

    def inside_outside(self, points: np.ndarray) -> np.ndarray:
        """F per point: 1 on the surface, < 1 inside."""
        p = np.abs(self.local(points)) / np.asarray(self.scale)
        p = np.maximum(p, 1e-12)
        xy = (p[:, 0] ** (2 / self.eps2) + p[:, 1] ** (2 / self.eps2)) ** (self.eps2 / self.eps1)
        return xy + p[:, 2] ** (2 / self.eps1)

    def radial_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance along the ray from the centre to the point: > 0 outside, metres."""
        norm = np.linalg.norm(self.local(points), axis=1)
        return norm * (1.0 - self.inside_outside(points) ** (-self.eps1 / 2))

    def volume(self) -> float:
        a_x, a_y, a_z = self.scale
        e1, e2 = self.eps1, self.eps2
        return float(2 * a_x * a_y * a_z * e1 * e2 * beta(e1 / 2 + 1, e1) * beta(e2 / 2, e2 / 2))

    def surface_grid(self, rings: int, segments: int) -> np.ndarray:
        """(rings - 1, segments, 3) surface points on latitude rings (poles excluded), parent frame."""
        def spow(base, exponent):
            return np.sign(base) * np.abs(base) ** exponent

        eta = np.linspace(-math.pi / 2, math.pi / 2, rings + 1)[1:-1]
        omega = np.linspace(-math.pi, math.pi, segments, endpoint=False)
        ce, se = np.cos(eta)[:, None], np.sin(eta)[:, None]
        cw, sw = np.cos(omega)[None, :], np.sin(omega)[None, :]
        a_x, a_y, a_z = self.scale
        x = a_x * spow(ce, self.eps1) * spow(cw, self.eps2)
        y = a_y * spow(ce, self.eps1) * spow(sw, self.eps2)
        z = a_z * spow(se, self.eps1) * np.ones_like(cw)
        return np.stack([x, y, z], axis=-1) @ np.asarray(self.R).T + self.t

    def mesh(self, rings: int = 48, segments: int = 96) -> trimesh.Trimesh:
        """Closed surface mesh (for display, sampling and checks), in the parent frame."""
        south, north = np.array([[0, 0, -self.scale[2]], [0, 0, self.scale[2]]]) @ np.asarray(self.R).T + self.t
        return capped_ring_mesh(self.surface_grid(rings, segments), south, north)

    def sample_surface(self, count: int, seed: int = 0) -> np.ndarray:
        """Near-uniform points by area (sampling the fine mesh by triangle area, not by angles)."""
        points, _ = trimesh.sample.sample_surface(self.mesh(), count, seed=seed)
        return np.asarray(points)

    def to_record(self) -> dict:
        return {"eps1": round(float(self.eps1), 6), "eps2": round(float(self.eps2), 6),
                "scale": [round(float(s), 6) for s in self.scale],
                "R": [[round(float(v), 9) for v in row] for row in np.asarray(self.R)],
                "t": [round(float(v), 9) for v in self.t]}

    def transformed(self, T: np.ndarray) -> "Superquadric":
        """The same shape in another frame: T maps this parent frame into the new one."""
        return Superquadric(self.eps1, self.eps2, self.scale, T[:3, :3] @ np.asarray(self.R),
                            T[:3, :3] @ np.asarray(self.t) + T[:3, 3])


def fit_quality(mesh: trimesh.Trimesh, parts: list[Superquadric], samples: int = 1000, seed: int = 0) -> dict:
    """Chamfer-L1 (mean of both directed mean distances) and 95% Hausdorff between the mesh
    surface and the union of the parts' surfaces, metres (mesh to parts by radial distance)."""
    mesh_points, _ = trimesh.sample.sample_surface(mesh, samples, seed=seed)
    to_parts = np.min([np.abs(p.radial_distance(mesh_points)) for p in parts], axis=0)
    union = trimesh.util.concatenate([p.mesh(rings=24, segments=48) for p in parts])
    sq_points, _ = trimesh.sample.sample_surface(union, samples, seed=seed)
    _, to_mesh, _ = trimesh.proximity.closest_point(mesh, sq_points)
    return {"chamfer_l1_m": round(float((to_parts.mean() + to_mesh.mean()) / 2), 6),
            "hausdorff95_m": round(float(max(np.percentile(to_parts, 95), np.percentile(to_mesh, 95))), 6)}


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= SIMILAR_REL_TOL * max(abs(a), abs(b), 1e-12)


def duality_scale_factor(eps2: float) -> float:
    """The scale factor s of the dual shape (docs/labels.md, "Superquadrics") (eps2' = 2 - eps2, turned by pi/4 about z)."""
    if eps2 < 1:
        return (1 - math.sqrt(2)) * eps2 + math.sqrt(2)
    return (math.sqrt(2) / 2 - 1) * eps2 + 2 - math.sqrt(2) / 2


def canonical(sq: Superquadric) -> Superquadric:
    """One label per shape (rules in docs/labels.md, "Superquadrics"):

    1. both exponents are clamped to EPS_RANGE;
    2. duality: when a_x ~ a_y and eps2 > 1, use eps2' = 2 - eps2, turn the frame by pi/4 about z
       and scale a_x = a_y by s(eps2) applied to their mean;
    3. axis mismatch: when eps1 ~ eps2 the axes are interchangeable; a cyclic permutation makes
       a_z the largest scale;
    4. a_x <= a_y, by a quarter turn about z when needed (the shape is symmetric in x and y);
    5. of the four frames related by half turns (the shape's own symmetries), the one whose
       rotation is closest to the identity (largest trace; ties broken by the column order).
    """
    e1, e2 = (float(np.clip(e, *EPS_RANGE)) for e in (sq.eps1, sq.eps2))
    a = np.asarray(sq.scale, float)
    R = np.asarray(sq.R, float)
    if e2 > 1 and _close(a[0], a[1]):
        mean = (a[0] + a[1]) / 2 * duality_scale_factor(e2)
        e2 = max(2 - e2, EPS_RANGE[0])  # the dual of eps2 = 2 is a square section: as sharp as the range allows
        a = np.array([mean, mean, a[2]])
        R = R @ _rot_z(math.pi / 4)
    if _close(e1, e2):
        largest = int(np.argmax(a))  # a cyclic permutation (a proper rotation) brings it to z
        order = [(largest + 1) % 3, (largest + 2) % 3, largest]
        a, R = a[order], R[:, order]
    if a[0] > a[1] and not _close(a[0], a[1]):
        a = a[[1, 0, 2]]
        R = R @ _rot_z(math.pi / 2)
    flips = [np.diag(d) for d in ((1, 1, 1), (-1, -1, 1), (-1, 1, -1), (1, -1, -1))]
    R = max((R @ f for f in flips), key=lambda m: (round(np.trace(m), 12), tuple(np.round(m.ravel(), 12))))
    return Superquadric(e1, e2, tuple(float(v) for v in a), R, np.asarray(sq.t, float))
