"""Geometry of object classes and instances (pure numpy/trimesh), from their templates.

Per sampled instance every class gives the same things: mesh, convex collision parts, named
keypoints and superquadric parts, all in the object frame whose origin is the centre of mass
(what the rigid-body solver needs). A deformable (``kind: deformable``: a film bag, a cloth) is a
sheet that may be open, so nothing here asks it for a volume: its origin is its rest mesh's area
centroid, its keypoints lie on rest-mesh vertices (the labels follow those vertices as the sheet
deforms) and its mass is the template's ``mass_kg`` or its area x ``FILM_AREAL_DENSITY``.

The split: ``generator.geometry.meshes`` knows mesh files (load, repair, check, decompose) and
nothing of templates; this module turns a template into its geometry, computing afresh on every
call; the ``Library`` memoises what these functions return, so nothing here is cached.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from generator.geometry import meshes, shapes
from generator.geometry.shapes import cloths
from generator.errors import ConfigError
from generator.schema import Vector3
from generator.geometry.superquadric_fit import MeshFit
from generator.geometry.superquadrics import Superquadric
from generator.library.templates import ObjectTemplate, Symmetry

SYMMETRY_MATCH_TOL = 0.05  # a symmetry must map each keypoint within this share of the object size onto one
# A render mesh stands in for the template's mesh when 95% of each one's vertices lie within this
# share of the object's size of the other's (two tessellations of one surface are a few mm apart)
RENDER_FRAME_TOL = 0.02
# a deformable without mass_kg: a 50 um polyethylene film (920 kg/m^3) is 0.046 kg/m^2; bags hold something
FILM_AREAL_DENSITY = 0.05  # kg per m^2 of its sheet (all faces)


def _read_only(array, dtype=float) -> np.ndarray:
    array = np.array(array, dtype)
    array.setflags(write=False)
    return array


def frozen_copy(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """A new mesh over read-only copies of ``mesh``'s vertices and faces (its metadata, where a
    mesh file's surface rides, kept): it can be moved, which gives it new arrays, but not edited
    in place. Copying the two arrays is what makes it cheap enough to hand out on every call."""
    return trimesh.Trimesh(_read_only(mesh.vertices), _read_only(mesh.faces, np.int64), process=False,
                           metadata=dict(mesh.metadata))


@dataclass(frozen=True)
class Geometry:
    """One instance in its object frame (origin at the centre of mass), metres; immutable: the
    mesh over read-only arrays (``frozen_copy``), the rest tuples and read-only arrays."""
    mesh: trimesh.Trimesh
    collision_parts: tuple[np.ndarray, ...]  # convex piece point sets; empty: the whole mesh's hull
    keypoint_names: tuple[str, ...]
    keypoints: np.ndarray
    # procedural shapes: their declared parts [(eps1, eps2, scale, centre, (axis, angle_deg))];
    # deformable mesh classes: a box-like part over the rest mesh; rigid mesh classes: None (their
    # parts are the class's fit, scaled)
    declared_superquadrics: tuple | None = None

    @classmethod
    def of(cls, mesh, collision_parts, keypoint_names, keypoints, declared_superquadrics=None) -> "Geometry":
        return cls(frozen_copy(mesh), tuple(_read_only(p) for p in collision_parts), tuple(keypoint_names),
                   _read_only(keypoints), None if declared_superquadrics is None else tuple(declared_superquadrics))


@dataclass(frozen=True)
class ClassGeometry:
    """A mesh class at scale 1: mesh centred on its centre of mass, where that centre lies in the
    mesh file's frame, collision parts and keypoints in the object frame."""
    mesh: trimesh.Trimesh
    centre: np.ndarray
    collision_parts: list[np.ndarray]
    keypoint_names: list[str]
    keypoints: np.ndarray
    deformable: bool = False


def mesh_file(template: ObjectTemplate) -> Path:
    source = template.mesh.file
    if source.startswith("ycb:"):
        return meshes.ycb_mesh_path(source[4:])
    return _relative(template, source)


def render_file(template: ObjectTemplate) -> Path:
    return _relative(template, template.render_mesh.file)


def _relative(template: ObjectTemplate, source: str) -> Path:
    path = Path(source)
    return path if path.is_absolute() else template.source_dir / path


def class_mesh(template: ObjectTemplate) -> tuple[trimesh.Trimesh, np.ndarray]:
    """(the class's mesh in its file frame, metres, repaired; its centre of mass, or a deformable's
    area centroid), loaded now."""
    sheet = template.kind == "deformable"
    with warnings.catch_warnings():
        if template.mesh.file.startswith("ycb:"):  # 20 shipped YCB scans need the same known repair: no news
            warnings.simplefilter("ignore", meshes.MeshRepairWarning)
        mesh = meshes.load_object_mesh(mesh_file(template), template.mesh.units, template.mesh.scale, sheet=sheet)
    return mesh, np.asarray(shapes.area_centroid(mesh) if sheet else mesh.center_mass, float)


def class_render_mesh(template: ObjectTemplate) -> trimesh.Trimesh:
    """The template's render mesh in the mesh file's frame, metres, loaded now."""
    source = template.render_mesh
    return meshes.load_render_mesh(render_file(template).resolve(), source.units, source.scale)


def check_render_frame(template: ObjectTemplate, labelled: trimesh.Trimesh, shown: trimesh.Trimesh) -> None:
    """Refuse a render mesh (``shown``) that is not the template's object (``labelled``, its class
    mesh) in the template's frame (its labels would not fit what is drawn), in one line naming both files."""
    drawn, labels = np.asarray(shown.vertices), np.asarray(labelled.vertices)
    worst = max(float(np.percentile(cKDTree(b).query(a)[0], 95)) for a, b in ((drawn, labels), (labels, drawn)))
    size = float(np.linalg.norm(labelled.extents))
    if worst > RENDER_FRAME_TOL * size:
        raise ConfigError(f"{render_file(template)}: not the shape of {mesh_file(template)} in its frame (their "
                          f"surfaces lie {1000 * worst:.1f} mm apart, at most {1000 * RENDER_FRAME_TOL * size:.1f} mm "
                          "is allowed); it cannot be drawn in its place")


def render_geometry(render_mesh: trimesh.Trimesh, centre: np.ndarray, dimensions: dict[str, float]) -> trimesh.Trimesh:
    """What is drawn of a mesh instance with a render mesh: that mesh (in the mesh file's frame)
    moved to the instance's object frame (centred on the class mesh's centre of mass, scaled), its
    surface (textures) kept; a new mesh."""
    mesh = render_mesh.copy()
    mesh.apply_translation(-centre)
    mesh.apply_scale(dimensions.get("scale", 1.0))
    return mesh


def class_geometry(template: ObjectTemplate, mesh: trimesh.Trimesh, centre: np.ndarray) -> ClassGeometry:
    """The class at scale 1 from its ``class_mesh``; a convex decomposition comes from its cache (or coacd)."""
    parts = []
    if template.collision == "convex_decomposition":
        parts = [p - centre for p in meshes.convex_decomposition(mesh)]
    names, points = _mesh_keypoints(template, mesh)
    centred = mesh.copy()
    centred.apply_translation(-centre)
    if template.kind == "deformable":  # each keypoint moves onto its nearest vertex, which the labels follow
        vertices = np.asarray(centred.vertices)
        return ClassGeometry(centred, centre, parts, names, vertices[cKDTree(vertices).query(points - centre)[1]], True)
    return ClassGeometry(centred, centre, parts, names, points - centre)


def _mesh_keypoints(template: ObjectTemplate, mesh: trimesh.Trimesh) -> tuple[list[str], np.ndarray]:
    """The template's keypoints, or by default the bounding-box centre and the extreme surface
    points along +-x, +-y, +-z of the file frame."""
    if template.keypoints:
        names = list(template.keypoints)
        return names, np.array([template.keypoints[n] for n in names], float)
    vertices = np.asarray(mesh.vertices)
    names, points = ["bbox_center"], [mesh.bounds.mean(axis=0)]
    for axis, label in enumerate("xyz"):
        for sign in (1, -1):
            names.append(f"extreme_{'+' if sign > 0 else '-'}{label}")
            points.append(vertices[int(np.argmax(sign * vertices[:, axis]))])
    return names, np.asarray(points, float)


def shape_geometry(template: ObjectTemplate, dimensions: dict[str, float]) -> Geometry:
    """A procedural instance, built now."""
    built = shapes.object_geometry(template.shape, dimensions)
    return Geometry.of(built.mesh, built.collision_parts, built.keypoint_names, built.keypoints,
                       built.superquadric_parts)


def scaled_geometry(cls: ClassGeometry, dimensions: dict[str, float]) -> Geometry:
    """A mesh class's instance: its class geometry scaled (a new mesh)."""
    s = dimensions.get("scale", 1.0)
    mesh = cls.mesh.copy()
    mesh.apply_scale(s)
    return Geometry.of(mesh, [s * p for p in cls.collision_parts], cls.keypoint_names, s * cls.keypoints,
                       _sheet_superquadric(mesh) if cls.deformable else None)


def _sheet_superquadric(mesh: trimesh.Trimesh) -> list[tuple]:
    """A deformable mesh's rest shape as one box-like part over its bounds (its labels fit parts to
    the deformed mesh of each scene; a fit of an open sheet at rest has no inside to go by). A flat
    sheet gets a thin slab whose top face it is (as the cloth shape's, generator/geometry/shapes/cloths.py)."""
    half = np.maximum(mesh.extents / 2, cloths.SHEET_HALF_THICKNESS_M)
    centre = mesh.bounds.mean(axis=0)
    centre[2] = mesh.bounds[1][2] - half[2]
    return [(0.1, 0.1, tuple(float(h) for h in half), tuple(float(c) for c in centre), ((0.0, 0.0, 1.0), 0.0))]


def nominal_dimensions(template: ObjectTemplate) -> dict[str, float]:
    if template.shape is None:
        return {"scale": 1.0}
    return {k: (lo + hi) / 2 for k, (lo, hi) in sorted(template.dimensions.items())}


def mass_kg(template: ObjectTemplate, geometry: Geometry, dimensions: dict[str, float]) -> float:
    if template.kind == "deformable":  # a sheet: its mass goes with its area
        if template.mass_kg is not None:
            return template.mass_kg * dimensions.get("scale", 1.0) ** 2
        return geometry.mesh.area * FILM_AREAL_DENSITY
    if template.mass_kg is not None:
        return template.mass_kg * dimensions.get("scale", 1.0) ** 3
    return max(geometry.mesh.volume, 1e-6) * 600.0


# --- symmetries and keypoint structure --------------------------------------------------------------

def symmetries(template: ObjectTemplate) -> dict[str, Symmetry]:
    """Each symmetry as a rotation about an axis through the centre of mass (object frame)."""
    if template.mesh is not None:
        return dict(template.symmetries)
    return {name: Symmetry(axis=axis, angle_deg=angle) for name, (axis, angle) in shapes.SHAPES[template.shape].symmetries.items()}


def rotation_about(axis: Vector3, angle_deg: float) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return Rotation.from_rotvec(axis * math.radians(angle_deg)).as_matrix()


def symmetry_permutations(template: ObjectTemplate, geometry: Geometry) -> dict[str, list[int] | str]:
    """Symmetry name -> keypoint permutation (index i moves to perm[i]), or "continuous", found
    geometrically on ``geometry`` (the nominal instance): each rotated keypoint must land on one."""
    points, size = geometry.keypoints, float(np.linalg.norm(geometry.mesh.extents))
    result: dict[str, list[int] | str] = {}
    for name, sym in symmetries(template).items():
        if sym.angle_deg is None:
            result[name] = "continuous"
            continue
        moved = points @ rotation_about(sym.axis, sym.angle_deg).T
        distance = np.linalg.norm(moved[:, None, :] - points[None, :, :], axis=2)
        perm = distance.argmin(axis=1)
        if distance.min(axis=1).max() > SYMMETRY_MATCH_TOL * size or len(set(perm.tolist())) != len(perm):
            raise ConfigError(f"template {template.name!r}: symmetry {name!r} does not map the keypoints onto each other")
        result[name] = [int(i) for i in perm]
    return result


def keypoint_skeleton(template: ObjectTemplate, names: list[str]) -> list[tuple[str, str]]:
    if template.shape is not None:
        return shapes.SHAPES[template.shape].skeleton(names)
    return list(template.skeleton)


def superquadric_parts(geometry: Geometry, dimensions: dict[str, float], class_fit: MeshFit | None) -> list:
    """The instance's superquadric parts in its object frame: exact (declared) for procedural
    shapes (and a deformable mesh's box over its rest mesh); for rigid mesh classes ``class_fit``
    (the class's fit at scale 1, object frame) scaled."""
    if geometry.declared_superquadrics is not None:
        return [Superquadric(e1, e2, tuple(scale), rotation_about(axis, angle_deg), np.asarray(centre))
                for e1, e2, scale, centre, (axis, angle_deg) in geometry.declared_superquadrics]
    s = dimensions.get("scale", 1.0)
    return [Superquadric(q.eps1, q.eps2, tuple(s * a for a in q.scale), q.R, s * q.t) for q in class_fit.parts]
