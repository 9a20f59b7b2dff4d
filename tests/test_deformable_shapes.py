"""The deformable shapes (polybag, pouch, cloth): what Blender's cloth solver and the labels rely on,
measured on the meshes (pure numpy/trimesh, no Blender)."""

from __future__ import annotations

import hashlib
import subprocess
import sys

import numpy as np
import pytest
import yaml

from generator.config import Config, validate
from generator.errors import ConfigError
from generator.geometry import shapes
from generator.geometry.shapes import cloths
from generator.library import object_geometry, resolve
from generator.library.templates import parse_template
from generator.recipe import sample_dimensions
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
    # the solver's springs: near-uniform edges of about 12-30 mm (a cell count rounded to a multiple of 4 stretches that a little), few slivers
    lengths = edge_lengths_mm(mesh)
    assert 11.0 <= np.median(lengths) <= 30.0 and np.percentile(lengths, 95) <= 40.0 and lengths.max() <= 45.0
    assert np.percentile(lengths, 2) >= 2.0
    assert 150 <= len(mesh.vertices) <= 320  # about TARGET_VERTICES: the cloth's cost grows with it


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


# --- templates and user meshes of kind: deformable ----------------------------------------------------

SHIPPED = resolve(Config())
DEFORMABLE = [t for t in SHIPPED.templates.values() if t.kind == "deformable"]


def test_the_shipped_deformables_are_sheets_of_plausible_mass_with_keypoints_their_symmetries_map():
    assert {t.name for t in DEFORMABLE} >= {"polybag", "pouch", "cloth"}
    grams = {t.name: 1000 * SHIPPED.mass_kg(t.name, object_geometry.nominal_dimensions(t)) for t in DEFORMABLE}
    assert 50 <= grams["polybag"] <= 300 and 10 <= grams["pouch"] <= 100 and 30 <= grams["cloth"] <= 150
    for template in DEFORMABLE:
        assert shapes.SHAPES[template.shape].sheet is not None and template.collision == "convex_hull"
        # closed bags are padded by pressure, an open cloth has none
        assert (template.cloth.pressure > 0) == (shapes.SHAPES[template.shape].sheet == "closed")
        SHIPPED.symmetry_permutations(template.name)  # raises where a half turn maps no keypoint onto another
    film, towel = SHIPPED.template("polybag").cloth, SHIPPED.template("cloth").cloth
    assert film.tension_stiffness > 2 * towel.tension_stiffness and film.bending_stiffness < towel.bending_stiffness


@pytest.mark.parametrize("name", ["polybag", "mailer", "pouch", "cloth"])
def test_what_the_library_hands_out_keeps_keypoints_on_vertices_for_any_sampled_instance(name):
    rng = np.random.default_rng(11)
    for _ in range(4):
        dims = sample_dimensions(SHIPPED.template(name), rng)
        vertices = np.asarray(SHIPPED.mesh(name, dims).vertices)
        _, points = SHIPPED.keypoints(name, dims)
        assert np.linalg.norm(points[:, None] - vertices[None], axis=2).min(axis=1).max() < 1e-9
        # the sheet's vertex order is the grid's, the same for every call (the cloth's vertices follow it)
        assert np.array_equal(vertices, SHIPPED.render_mesh(name, dims).vertices)



@pytest.mark.parametrize("change, message", [
    ({"collision": "convex_decomposition"}, "leave 'collision' out"),
    ({"friction": 0.5}, "cloth.friction"),
    ({"kind": "rigid", "cloth": None}, "needs kind: deformable"),
    ({"shape": "box", "dimensions": {"length_m": [0.1, 0.1], "width_m": [0.1, 0.1], "height_m": [0.1, 0.1]}},
     "needs kind: rigid"),
    ({"cloth": {"pressure": 2.0}}, "needs a closed bag"),
], ids=["collision", "friction", "rigid_sheet", "deformable_box", "pressured_cloth"])
def test_what_a_deformable_template_may_not_declare_is_refused_in_one_line(tmp_path, change, message):
    raw = {**yaml.safe_load((REPO / "templates" / "objects" / "cloth.yaml").read_text()), **change}
    raw = {key: value for key, value in raw.items() if value is not None}  # None: the field left out
    with pytest.raises(ConfigError) as error:
        parse_template(raw, tmp_path / "cloth.yaml", tmp_path)
    assert message in str(error.value) and "\n" not in str(error.value) and "cloth.yaml" in str(error.value)


def test_cloth_settings_on_a_rigid_template_are_refused():
    raw = {**yaml.safe_load((REPO / "templates" / "objects" / "box.yaml").read_text()), "cloth": {"friction": 2}}
    with pytest.raises(ConfigError, match="kind: deformable only"):
        parse_template(raw, REPO / "box.yaml", REPO)


def _sheet_obj(path, size=0.2, cells=20):
    """A flat square sheet as an OBJ, a grid of ``cells`` x ``cells``."""
    xs = np.linspace(-size / 2, size / 2, cells + 1) + 0.03  # off-centre in its file, so the origin must move
    grid = shapes.sheets.grid_sheet(xs, xs)
    grid.export(path)
    return grid


def test_a_user_mesh_whose_sidecar_says_deformable_is_an_open_sheet_centred_on_its_area(tmp_path):
    grid = _sheet_obj(tmp_path / "napkin.obj")
    (tmp_path / "napkin.yaml").write_text(yaml.safe_dump({
        "kind": "deformable", "mass_kg": 0.02, "cloth": {"bending_stiffness": 0.1, "friction": 8},
        "keypoints": {"corner": [0.13, 0.13, 0.0], "near_middle": [0.031, 0.029, 0.0]},
        "material": {"family": "paper", "palette": [[0.9, 0.9, 0.9]]}}), encoding="utf-8")
    config = validate({"objects": {"mesh_paths": [str(tmp_path / "napkin.obj")], "classes": {"napkin": 1}}}, "test")
    library = resolve(config)
    assert library.is_deformable("napkin") and library.template("napkin").cloth.friction == 8
    mesh = library.mesh("napkin", {"scale": 1.0})
    assert not mesh.is_watertight and len(mesh.vertices) == len(grid.vertices)
    assert np.allclose(mesh.bounds, [[-0.1, -0.1, 0.0], [0.1, 0.1, 0.0]], atol=1e-9)  # the sheet's area centroid
    names, points = library.keypoints("napkin", {"scale": 1.0})
    assert names == ["corner", "near_middle"]
    assert np.allclose(points, [[0.1, 0.1, 0.0], [0.0, 0.0, 0.0]], atol=1e-9)  # each on its nearest vertex
    assert library.mass_kg("napkin", {"scale": 2.0}) == pytest.approx(0.08)  # four times the area
    (part,) = library.superquadrics("napkin", {"scale": 1.0})
    assert np.allclose(part.scale, [0.1, 0.1, cloths.SHEET_HALF_THICKNESS_M])
    assert np.allclose(part.t, [0.0, 0.0, -cloths.SHEET_HALF_THICKNESS_M])  # the sheet is its top face


def test_a_deformable_user_sheet_with_pressure_or_a_render_mesh_is_refused(tmp_path):
    _sheet_obj(tmp_path / "rag.obj")
    (tmp_path / "rag.yaml").write_text(yaml.safe_dump({"kind": "deformable", "cloth": {"pressure": 3.0}}), encoding="utf-8")
    with pytest.raises(ConfigError, match="rag.yaml: cloth.pressure: the mesh is an open sheet"):
        resolve(validate({"objects": {"mesh_paths": [str(tmp_path / "rag.obj")]}}, "test"))
    (tmp_path / "rag.yaml").write_text(yaml.safe_dump({"kind": "deformable", "render_mesh": {"file": "rag.obj"}}),
                                       encoding="utf-8")
    with pytest.raises(ConfigError, match="no render_mesh"):
        resolve(validate({"objects": {"mesh_paths": [str(tmp_path / "rag.obj")]}}, "test"))
