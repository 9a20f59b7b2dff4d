"""Procedural object shapes (pure numpy/trimesh): one module per shape holds its mesh builder,
convex collision pieces, keypoints, skeleton, superquadric parts and symmetries; ``SHAPES``
names them. Adding a shape is a module and a table entry.

Every builder returns a ``trimesh.Trimesh`` in metres with its real size; ``object_geometry``
re-centres an instance so that its origin is the centre of mass (what the rigid-body solver
needs), or for a deformable shape (``ShapeDef.sheet``: a film bag, a cloth) its area centroid: a
sheet has no solid inside, and an open one no volume. Nothing is memoised here: the ``Library``
keeps what it builds.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Callable, Mapping

import numpy as np
import trimesh

from generator.geometry.shapes import (boxes, bottles, bowls, brackets, cloths, cylinders, ellipsoids, mugs, polybags,
                                       pouches, tori, tubes)
from generator.geometry.shapes.boxes import box
from generator.geometry.shapes.bowls import bowl
from generator.geometry.shapes.construction import capped_ring_mesh
from generator.geometry.shapes.cylinders import cylinder
from generator.geometry.shapes.ellipsoids import ellipsoid
from generator.geometry.shapes.tori import torus

__all__ = ["SHAPES", "ShapeDef", "ShapeGeometry", "area_centroid", "object_geometry", "box", "bowl", "capped_ring_mesh",
           "cylinder", "ellipsoid", "torus"]


@dataclass(frozen=True)
class ShapeDef:
    """Everything a procedural shape is, in its builder's frame (before re-centring on the centre
    of mass); every builder takes the shape's dimensions as keyword arguments, in metres."""

    mesh: Callable[..., trimesh.Trimesh]
    keypoints: Callable[..., list[tuple[str, tuple[float, float, float]]]]
    skeleton: Callable[[list[str]], list[tuple[str, str]]]
    # (eps1, eps2, (a_x, a_y, a_z), centre[, (axis, angle in degrees): the part's rotation, default none])
    superquadric_parts: Callable[..., list[tuple]]
    # name -> rotation about an axis through the centre of mass: (axis, angle in degrees; None = any angle)
    symmetries: Mapping[str, tuple[tuple[float, float, float], float | None]] = field(default_factory=dict)
    collision_parts: Callable[..., list[np.ndarray]] | None = None  # None: the mesh's convex hull
    # deformable shapes (kind: deformable templates): "closed" (a bag, watertight) or "open" (a cloth);
    # their keypoints lie on mesh vertices
    sheet: str | None = None

    def parameters(self) -> list[str]:
        return list(inspect.signature(self.mesh).parameters)


SHAPES: Mapping[str, ShapeDef] = MappingProxyType({
    "box": ShapeDef(box, boxes.keypoints, boxes.skeleton, boxes.superquadric_parts, boxes.SYMMETRIES),
    "cylinder": ShapeDef(cylinder, cylinders.keypoints, cylinders.skeleton, cylinders.superquadric_parts,
                         cylinders.SYMMETRIES),
    "bottle": ShapeDef(bottles.bottle, bottles.keypoints, bottles.skeleton, bottles.superquadric_parts,
                       bottles.SYMMETRIES),
    "mug": ShapeDef(mugs.mug, mugs.keypoints, mugs.skeleton, mugs.superquadric_parts, mugs.SYMMETRIES,
                    mugs.collision_parts),
    "bowl": ShapeDef(bowl, bowls.keypoints, bowls.skeleton, bowls.superquadric_parts, bowls.SYMMETRIES,
                     bowls.collision_parts),
    "ellipsoid": ShapeDef(ellipsoid, ellipsoids.keypoints, ellipsoids.skeleton, ellipsoids.superquadric_parts,
                          ellipsoids.SYMMETRIES),
    "tube": ShapeDef(tubes.tube, tubes.keypoints, tubes.skeleton, tubes.superquadric_parts, tubes.SYMMETRIES,
                     tubes.collision_parts),
    "bracket": ShapeDef(brackets.bracket, brackets.keypoints, brackets.skeleton, brackets.superquadric_parts,
                        brackets.SYMMETRIES, brackets.collision_parts),
    "torus": ShapeDef(torus, tori.keypoints, tori.skeleton, tori.superquadric_parts, tori.SYMMETRIES,
                      tori.collision_parts),
    "polybag": ShapeDef(polybags.polybag, polybags.keypoints, polybags.skeleton, polybags.superquadric_parts,
                        polybags.SYMMETRIES, sheet="closed"),
    "pouch": ShapeDef(pouches.pouch, pouches.keypoints, pouches.skeleton, pouches.superquadric_parts,
                      pouches.SYMMETRIES, sheet="closed"),
    "cloth": ShapeDef(cloths.cloth, cloths.keypoints, cloths.skeleton, cloths.superquadric_parts, cloths.SYMMETRIES,
                      sheet="open"),
})


def area_centroid(mesh: trimesh.Trimesh) -> np.ndarray:
    """The centroid of a mesh's surface (its triangles' centroids weighted by area; the origin for a
    mesh of no area, such as a damaged sheet read back with every vertex in one point)."""
    return (mesh.triangles_center * mesh.area_faces[:, None]).sum(axis=0) / max(float(mesh.area), 1e-18)


@dataclass(frozen=True)
class ShapeGeometry:
    """One instance in its object frame (origin at the centre of mass), metres."""

    mesh: trimesh.Trimesh
    collision_parts: list[np.ndarray]  # convex piece point sets; empty: the whole mesh's hull
    keypoint_names: list[str]
    keypoints: np.ndarray  # (K, 3)
    # [(eps1, eps2, (a_x, a_y, a_z), centre, (axis, angle_deg))]
    superquadric_parts: list[tuple]


def object_geometry(shape: str, dimensions: dict[str, float]) -> ShapeGeometry:
    """Build an instance once and move every piece of it into the object frame."""
    definition = SHAPES[shape]
    mesh = definition.mesh(**dimensions)
    if definition.sheet is not None:
        centre = area_centroid(mesh)
    else:
        centre = mesh.center_mass if mesh.is_volume else mesh.bounds.mean(axis=0)
    mesh.apply_translation(-centre)
    parts = [p - centre for p in definition.collision_parts(**dimensions)] if definition.collision_parts else []
    named = definition.keypoints(**dimensions)
    superquadrics = [(part[0], part[1], part[2], tuple(np.asarray(part[3]) - centre),
                      part[4] if len(part) > 4 else ((0.0, 0.0, 1.0), 0.0))
                     for part in definition.superquadric_parts(**dimensions)]
    return ShapeGeometry(mesh, parts, [n for n, _ in named], np.array([p for _, p in named], dtype=float) - centre,
                         superquadrics)
