"""A deformable item's settled sheet as the labels see it (docs/labels.md, "Deformable items"): the
rest mesh's faces on the world vertices the cloth solver left, drawn two-sided (a cloth is an open
sheet, and a crumpled bag's film can fold through itself), its centre of mass on the sheet, and
superquadrics fitted to it per scene."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import trimesh

from generator.geometry.raster import TWO_SIDED
from generator.geometry.shapes import area_centroid
from generator.geometry.superquadric_fit import FitSettings, fit_superquadric
from generator.geometry.superquadrics import canonical

FIT_SEED = 0


def deformed_mesh(rest: trimesh.Trimesh, vertices: np.ndarray) -> trimesh.Trimesh:
    """The rest mesh's faces on ``vertices`` (world frame, the rest mesh's vertex order)."""
    vertices = np.asarray(vertices, float)
    if vertices.shape != rest.vertices.shape:
        raise ValueError(f"deformed vertices {vertices.shape} do not match the rest mesh's {rest.vertices.shape}")
    mesh = trimesh.Trimesh(vertices, np.asarray(rest.faces), process=False)
    mesh.metadata[TWO_SIDED] = True
    return mesh


def centre_of_mass(mesh: trimesh.Trimesh) -> np.ndarray:
    """A sheet's mass lies in its film: its area centroid (what a volume centre of mass would be for
    an open cloth is undefined)."""
    return area_centroid(mesh)


def superquadrics(mesh: trimesh.Trimesh, settings: FitSettings) -> list:
    """One superquadric fitted to the deformed sheet's surface with the library's fitting (world
    frame, canonical). A deformed shape never recurs, so it is fitted per scene, cheaper than a mesh
    class's cached fit: on the fitting's coarse subsample (so no refinement pass), without the
    similarity-switch rounds (on draped sheets and squashed bags they found no better minimum, at
    twice the cost) and without a convex decomposition (which needs a closed mesh): about 2.4 s a
    1500-vertex sheet on a loaded 2-core machine, 5.5 s with the switch rounds (the shipped sheets have
    about 200)."""
    points, _ = trimesh.sample.sample_surface(mesh, settings.coarse_points, seed=FIT_SEED)
    return [canonical(fit_superquadric(points, replace(settings, switch_rounds=0)).sq)]
