"""The deformable shapes (polybag, pouch, cloth): what Blender's cloth solver and the labels rely on,
measured on the meshes (pure numpy/trimesh, no Blender)."""

from __future__ import annotations

import hashlib
import subprocess
import sys

import numpy as np
import pytest

from generator.geometry import shapes
from tests.conftest import REPO

pytestmark = pytest.mark.pure  # no Blender: the same on both wheels, run on one (Makefile)

# (shape, dimensions, the extents asked for along x, y, z, closed)
CASES = [
    ("polybag", {"length_m": 0.28, "width_m": 0.2, "height_m": 0.04}, (0.28, 0.2, 0.04), True),  # padded mailer
    ("polybag", {"length_m": 0.15, "width_m": 0.1, "height_m": 0.005}, (0.15, 0.1, 0.005), True),  # flat bag
    ("pouch", {"width_m": 0.16, "height_m": 0.2, "gusset_m": 0.05}, (0.16, 0.05, 0.2), True),  # stand-up
    ("pouch", {"width_m": 0.1, "height_m": 0.12, "gusset_m": 0.008}, (0.1, 0.008, 0.12), True),  # flat sachet
    ("cloth", {"length_m": 0.35, "width_m": 0.3}, (0.35, 0.3, 0.0), False),
    ("cloth", {"length_m": 0.2, "width_m": 0.2}, (0.2, 0.2, 0.0), False),
]
IDS = ["padded_bag", "flat_bag", "standup_pouch", "sachet", "towel", "rag"]


def edge_lengths_mm(mesh):
    edges = mesh.edges_unique
    return 1000 * np.linalg.norm(mesh.vertices[edges[:, 0]] - mesh.vertices[edges[:, 1]], axis=1)


@pytest.mark.parametrize("shape, dims, extents, closed", CASES, ids=IDS)
def test_sheets_are_closed_where_claimed_sized_as_asked_and_finely_and_evenly_triangulated(shape, dims, extents, closed):
    built = shapes.object_geometry(shape, dims)
    mesh = built.mesh
    assert shapes.SHAPES[shape].sheet == ("closed" if closed else "open")
    assert mesh.is_winding_consistent
    if closed:
        assert mesh.is_watertight and mesh.volume > 0
    else:  # one sheet: every boundary edge lies on the rectangle's rim, none inside it
        assert not mesh.is_watertight
        boundary = mesh.edges_sorted[np.unique(mesh.edges_sorted, axis=0, return_counts=True)[1][
            np.unique(mesh.edges_sorted, axis=0, return_inverse=True)[1].ravel()] == 1]
        rim = np.isclose(np.abs(mesh.vertices[boundary.ravel(), 0]), extents[0] / 2) | \
            np.isclose(np.abs(mesh.vertices[boundary.ravel(), 1]), extents[1] / 2)
        assert rim.all() and np.ptp(mesh.vertices[:, 2]) == 0
    assert np.allclose(mesh.extents, extents, atol=1e-9)
    # the solver's springs: near-uniform edges of about 6-9 mm (cell diagonals up to 13 mm), few slivers
    lengths = edge_lengths_mm(mesh)
    assert 5.5 <= np.median(lengths) <= 9.5 and np.percentile(lengths, 95) <= 13.0 and lengths.max() <= 15.0
    assert np.percentile(lengths, 2) >= 2.0
    assert 200 <= len(mesh.vertices) <= 1600


@pytest.mark.parametrize("shape, dims, extents, closed", CASES, ids=IDS)
def test_keypoints_sit_on_vertices_and_the_origin_is_the_area_centroid(shape, dims, extents, closed):
    built = shapes.object_geometry(shape, dims)
    vertices = np.asarray(built.mesh.vertices)
    nearest = np.linalg.norm(built.keypoints[:, None, :] - vertices[None], axis=2).min(axis=1)
    assert nearest.max() < 1e-9 and len(set(built.keypoint_names)) == len(built.keypoint_names)
    # independent of the mesh's own face weights: the mean of uniform samples of its surface
    samples = built.mesh.sample(200_000, seed=5)
    assert np.linalg.norm(samples.mean(axis=0)) < 1e-3
    # corners lie at the extreme corners of the item; every keypoint in the skeleton is named
    corners = built.keypoints[[n.startswith("corner_") for n in built.keypoint_names]]
    assert len(corners) == 4
    names = set(built.keypoint_names)
    assert all(a in names and b in names for a, b in shapes.SHAPES[shape].skeleton(built.keypoint_names))


def test_seal_keypoints_lie_on_the_seals():
    dims = {"length_m": 0.25, "width_m": 0.18, "height_m": 0.03}
    built = shapes.object_geometry("polybag", dims)
    points = dict(zip(built.keypoint_names, built.keypoints))
    for name, p in points.items():
        if name.startswith("seal_"):  # on an end, in the seam's plane (where the two faces meet)
            assert abs(abs(p[0]) - 0.125) < 1e-9 and abs(p[2] - points["corner_+x+y"][2]) < 1e-9
    assert points["middle_top"][2] - points["middle_bottom"][2] == pytest.approx(0.03)
    pouch = shapes.object_geometry("pouch", {"width_m": 0.16, "height_m": 0.2, "gusset_m": 0.05})
    points = dict(zip(pouch.keypoint_names, pouch.keypoints))
    low = pouch.mesh.vertices[:, 2].min()
    for k in range(3):  # the top seal is the highest line, the floor's middle line the lowest
        assert points[f"seal_top_{k}"][2] == pytest.approx(pouch.mesh.vertices[:, 2].max())
        assert points[f"bottom_{k}"][2] == pytest.approx(low) and abs(points[f"bottom_{k}"][1]) < 1e-9


BUILD = """
import hashlib, sys
import numpy as np
from generator.geometry import shapes
g = shapes.object_geometry(sys.argv[1], {k: float(v) for k, v in (a.split('=') for a in sys.argv[2:])})
print(hashlib.sha256(np.ascontiguousarray(g.mesh.vertices).tobytes() + np.ascontiguousarray(g.mesh.faces, '<i8').tobytes()
                     + np.ascontiguousarray(g.keypoints).tobytes()).hexdigest())
"""


@pytest.mark.parametrize("shape, dims, extents, closed", CASES[::2], ids=IDS[::2])
def test_the_same_dimensions_give_the_same_vertices_in_the_same_order_in_another_process(shape, dims, extents, closed):
    here = shapes.object_geometry(shape, dims)
    digest = hashlib.sha256(np.ascontiguousarray(here.mesh.vertices).tobytes()
                            + np.ascontiguousarray(here.mesh.faces, "<i8").tobytes()
                            + np.ascontiguousarray(here.keypoints).tobytes()).hexdigest()
    args = [f"{k}={v!r}" for k, v in dims.items()]
    result = subprocess.run([sys.executable, "-c", BUILD, shape, *args], cwd=REPO, capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip() == digest
