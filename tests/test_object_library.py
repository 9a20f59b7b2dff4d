"""The object library: YCB classes, procedural classes, user meshes and their failure modes."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh
import yaml

from generator.geometry import meshes, shapes
from generator.library import object_geometry
from generator.errors import ConfigError
from generator.config import Config, load_config, validate
from generator.library import resolve
from generator.annotations.coco import keypoint_schema

METAGRASPNET_YCB = [
    "003_cracker_box", "004_sugar_box", "008_pudding_box", "009_gelatin_box", "002_master_chef_can",
    "005_tomato_soup_can", "007_tuna_fish_can", "010_potted_meat_can", "006_mustard_bottle", "021_bleach_cleanser",
    "011_banana", "013_apple", "014_lemon", "016_pear", "017_orange", "015_peach", "018_plum", "024_bowl", "025_mug",
    "019_pitcher_base", "035_power_drill", "037_scissors", "040_large_marker", "036_wood_block", "061_foam_brick",
]
SHIPPED = resolve(Config())
YCB_CLASSES = [t for t in SHIPPED.templates.values() if t.mesh is not None and t.mesh.file.startswith("ycb:")]


def user_library(*paths):
    """The library of a config whose mesh_paths are ``paths``."""
    return resolve(validate({"objects": {"mesh_paths": [str(p) for p in paths]}}, "test"), "test")


def test_the_25_metagraspnet_ycb_classes_are_shipped():
    assert set(METAGRASPNET_YCB) <= {t.name for t in YCB_CLASSES}


@pytest.mark.parametrize("template", YCB_CLASSES, ids=lambda t: t.name)
def test_every_ycb_class_loads_closed_with_keypoints_in_its_box(template):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", meshes.MeshRepairWarning)
        geometry = SHIPPED.geometry(template.name, {"scale": 1.0})
    mesh = geometry.mesh
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    lo, hi = mesh.bounds
    assert np.all(geometry.keypoints >= lo - 1e-3) and np.all(geometry.keypoints <= hi + 1e-3)
    schema = keypoint_schema(SHIPPED, template.name)
    assert len(schema["keypoints"]) == len(geometry.keypoints) >= 3
    # every declared symmetry maps the object onto itself: its surface points onto its surface
    samples = mesh.sample(300, seed=0)
    for name, sym in object_geometry.symmetries(template).items():
        angle = sym.angle_deg if sym.angle_deg is not None else 37.0
        moved = samples @ object_geometry.rotation_about(sym.axis, angle).T
        assert np.median(np.abs(trimesh.proximity.signed_distance(mesh, moved))) < 0.004, name


def test_fitted_parts_are_shipped_for_every_ycb_class(monkeypatch):
    def refuse(*_):
        raise AssertionError("a YCB fit or decomposition was computed instead of read from assets/cache")

    monkeypatch.setattr(meshes, "compute_decomposition", refuse)
    from generator.geometry import superquadric_fit

    monkeypatch.setattr(superquadric_fit, "fit_mesh", refuse)
    library = resolve(Config())  # a fresh library: nothing fitted in this process yet
    for template in YCB_CLASSES:
        fit = library.class_fit(template.name)
        assert fit.parts and fit.quality["chamfer_l1_m"] < 0.012, (template.name, fit.quality)


def _write_box(path, size=(0.06, 0.04, 0.03)):
    trimesh.creation.box(extents=size).export(path)
    return path


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl", ".glb"])
def test_user_mesh_formats_become_classes(tmp_path, suffix):
    _write_box(tmp_path / f"widget{suffix}")
    library = user_library(tmp_path / f"widget{suffix}")
    assert library.user_classes == ("widget",)
    geometry = library.geometry("widget", {"scale": 1.0})
    assert np.allclose(sorted(geometry.mesh.extents), [0.03, 0.04, 0.06], atol=1e-6)
    assert np.linalg.norm(geometry.mesh.center_mass) < 1e-9


def test_what_the_library_hands_out_never_changes_what_it_keeps():
    library = resolve(Config())
    dims = {"length_m": 0.1, "width_m": 0.06, "height_m": 0.04}
    half = np.array([0.05, 0.03, 0.02])  # a box's centre of mass is its middle: its corners lie at +-half
    library.mesh("box", dims).apply_translation((1.0, 0.0, 0.0))  # as the pipeline poses a mesh
    library.mesh("box", dims).vertices[:] = 0.0  # a copy: the caller's to edit
    geometry = library.geometry("box", dims)
    geometry.mesh.apply_scale(2.0)  # moving a geometry's mesh gives it new arrays of its own
    names, points = library.keypoints("box", dims)
    points += 1.0
    for mesh in (library.mesh("box", dims), library.geometry("box", dims).mesh, library.render_mesh("box", dims)):
        assert np.allclose(np.abs(mesh.vertices), half)
    corners = [i for i, n in enumerate(names) if n.startswith("corner_")]
    assert np.allclose(np.abs(library.keypoints("box", dims)[1][corners]), half)
    # a geometry cannot be edited in place
    mug = library.geometry("mug", object_geometry.nominal_dimensions(library.template("mug")))
    assert mug.collision_parts
    for array in (mug.mesh.vertices, mug.mesh.faces, mug.keypoints, mug.collision_parts[0]):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 0


def test_a_library_keeps_the_meshes_it_read_and_a_new_one_reads_the_files_again(tmp_path):
    _write_box(tmp_path / "widget.stl", size=(0.06, 0.04, 0.03))
    library = user_library(tmp_path / "widget.stl")
    assert np.allclose(sorted(library.mesh("widget", {"scale": 1.0}).extents), [0.03, 0.04, 0.06])
    _write_box(tmp_path / "widget.stl", size=(0.08, 0.05, 0.02))  # the user edits the mesh
    assert np.allclose(sorted(library.mesh("widget", {"scale": 2.0}).extents), [0.06, 0.08, 0.12])  # as first read
    assert np.allclose(sorted(user_library(tmp_path / "widget.stl").mesh("widget", {"scale": 1.0}).extents),
                       [0.02, 0.05, 0.08])


def test_memoised_values_are_built_once_per_key_and_the_least_recently_used_go_first():
    from generator.library import DERIVED_MEMO_SIZE

    library, built = resolve(Config()), []

    def value(key):
        return library.memoised("test", key, lambda: built.append(key) or key)

    assert [value(k) for k in (1, 2, 1)] == [1, 2, 1] and built == [1, 2]
    assert resolve(Config()).memoised("test", 1, lambda: "other library") == "other library"
    for key in range(3, DERIVED_MEMO_SIZE + 2):  # fills the memo: 2 is the least recently used, then goes
        value(key)
    value(1), value(2)
    assert built.count(1) == 1 and built.count(2) == 2


def test_sidecar_sets_units_mass_keypoints_and_symmetries(tmp_path):
    _write_box(tmp_path / "plate.stl", size=(80.0, 60.0, 10.0))  # millimetres
    (tmp_path / "plate.yaml").write_text(yaml.safe_dump({
        "name": "steel_plate", "category_id": 77, "units": "mm", "mass_kg": 0.4, "friction": 0.3,
        "keypoints": {"top": [0, 0, 0.005], "bottom": [0, 0, -0.005]}, "skeleton": [["top", "bottom"]],
        "symmetries": {"flip": {"axis": [1, 0, 0], "angle_deg": 180}},
        "material": {"palette": [[0.6, 0.6, 0.6]], "metallic": [0.9, 1.0]},
    }, sort_keys=False), encoding="utf-8")
    config = validate({"objects": {"mesh_paths": [str(tmp_path / "plate.stl")], "classes": {"steel_plate": 1}}}, "test")
    library = resolve(config)
    template = library.template("steel_plate")
    assert template.category_id == 77 and template.friction == 0.3
    assert library.mass_kg("steel_plate", {"scale": 1.0}) == pytest.approx(0.4)
    geometry = library.geometry("steel_plate", {"scale": 1.0})
    assert np.allclose(sorted(geometry.mesh.extents), [0.01, 0.06, 0.08])
    schema = keypoint_schema(library, "steel_plate")
    assert list(schema["keypoints"]) == ["top", "bottom"] and schema["skeleton"] == [[1, 2]]
    assert schema["symmetries"] == {"flip": [1, 0]}  # the half turn about x swaps top and bottom


def test_a_folder_in_the_ycb_download_layout_gives_one_class_per_folder(tmp_path):
    for name in ("900_red_block", "901_blue_block"):
        (tmp_path / name / "google_16k").mkdir(parents=True)
        _write_box(tmp_path / name / "google_16k" / "textured.obj")
    assert user_library(tmp_path).user_classes == ("900_red_block", "901_blue_block")


def test_a_concave_user_mesh_collides_as_its_cached_decomposition(tmp_path, monkeypatch):
    monkeypatch.setenv("BINSYNTH_CACHE_DIR", str(tmp_path / "cache"))
    tray = shapes.bowl(radius_m=0.06, height_m=0.04, wall_m=0.005)  # any concave, closed mesh
    tray.export(tmp_path / "tray.stl")
    library = user_library(tmp_path / "tray.stl")
    assert library.template("tray").collision == "convex_decomposition"
    parts = library.collision_parts("tray", {"scale": 1.0})
    assert len(parts) >= 2 and all(p.is_convex for p in parts)
    assert len(list((tmp_path / "cache").glob("coacd_*.json"))) == 1
    # a second class from the same mesh reads the cache instead of decomposing again
    monkeypatch.setattr(meshes, "compute_decomposition", lambda mesh: pytest.fail("decomposed twice"))
    (tmp_path / "again").mkdir()
    tray.export(tmp_path / "again" / "tray_copy.stl")
    assert len(user_library(tmp_path / "again" / "tray_copy.stl").collision_parts("tray_copy", {"scale": 1.0})) == len(parts)


def _open_tube(path):
    can = trimesh.creation.cylinder(radius=0.03, height=0.08, sections=24)
    can.update_faces(np.abs(can.face_normals[:, 2]) < 0.5)  # drop both caps: large holes no repair fills
    can.export(path)


def _flat_sheet(path):
    trimesh.Trimesh([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0.05, 0.05, 0]], [[0, 1, 2], [1, 3, 2], [0, 2, 1], [1, 2, 3]],
                    process=False).export(path)


@pytest.mark.parametrize("make, file_name, message", [
    (lambda p: None, "missing.stl", "not found"),
    (lambda p: p.write_bytes(b"solid nonsense\nthis is not an stl\n"), "garbage.stl", "no triangles"),
    (lambda p: _write_box(p, size=(2.0, 1.0, 1.0)), "huge_mug.stl", "set 'units'"),
    (_open_tube, "open_tube.stl", "not closed"),
    (_flat_sheet, "sheet.ply", "no volume"),
    (lambda p: p.write_bytes(b"glTF\x02\x00\x00\x00garbage"), "broken.glb", "cannot read mesh"),
    (lambda p: p.write_text("hello"), "notes.txt", "unsupported mesh format"),
], ids=["missing", "garbage", "wrong_units", "open", "zero_volume", "broken_glb", "not_a_mesh"])
def test_broken_user_meshes_fail_in_one_line_when_the_config_is_read(tmp_path, make, file_name, message):
    path = tmp_path / file_name
    make(path)
    config_file = tmp_path / "config.yaml"
    config_file.write_text(yaml.safe_dump({"objects": {"mesh_paths": [str(path)]}}), encoding="utf-8")
    with pytest.raises(ConfigError) as error:
        resolve(load_config(config_file), str(config_file))
    text = str(error.value)
    assert message in text and "\n" not in text and file_name in text


def test_a_repairable_mesh_is_repaired_with_a_warning(tmp_path):
    box = trimesh.creation.box(extents=(0.05, 0.04, 0.03))
    doubled = trimesh.Trimesh(box.vertices, np.vstack([box.faces, box.faces[:1], [[0, 0, 1]]]), process=False)
    doubled.export(tmp_path / "doubled.ply")
    with pytest.warns(meshes.MeshRepairWarning, match="repaired mesh"):
        mesh = meshes.load_object_mesh(tmp_path / "doubled.ply")
    assert mesh.is_watertight and mesh.volume == pytest.approx(0.05 * 0.04 * 0.03)


def test_a_user_class_may_not_shadow_a_shipped_template(tmp_path):
    _write_box(tmp_path / "mug.stl")
    with pytest.raises(ConfigError, match="taken by a shipped template"):
        user_library(tmp_path / "mug.stl")


def test_a_ycb_mug_dropped_into_the_bin_rests_on_its_floor():
    """Real Bullet through bpy: the concave mug (coacd compound) neither falls through nor hovers."""
    from generator.blender import backend
    from generator.recipe import sample_scene_recipe

    config = validate({"objects": {"count": [1, 1], "classes": {"025_mug": 1}}}, "mug test")
    library = resolve(config)
    for scene_id in range(3):  # three random drop orientations
        recipe = sample_scene_recipe(config, library, scene_id)
        _, result, _ = backend.build_and_drop(recipe, config, library)
        assert not result.removed and all(w["settled"] for w in result.waves)
        mesh = library.mesh("025_mug", recipe.objects[0].dimensions)
        mesh.apply_transform(result.poses[1])
        floor_top = recipe.bin.floor_thickness_m
        lowest = float(mesh.vertices[:, 2].min())
        assert abs(lowest - floor_top) < 0.002, (scene_id, lowest - floor_top)
