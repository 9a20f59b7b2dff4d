"""A YCB download's textured meshes drawn on the shipped YCB labels, and distractors on the table
(real bpy and Cycles for the renders)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from generator.errors import ConfigError
from generator.config import validate
from generator.library import resolve
from generator.recipe import sample_scene_recipe
from generator.recipe.finishes import RANDOM_TEXTURES
from generator.io.images import read_depth_exr, read_instance_png, read_rgb_png
from tests.conftest import TINY_CONFIG, generate_dataset

TEXTURE_RGB = (30, 190, 40)  # green: the shipped cracker box is red, and so is the bin


def write_ycb_download(root: Path, name: str, shift_m=(0.0, 0.0, 0.0)) -> Path:
    """``root/<name>/google_16k/textured.obj`` with ``textured.mtl`` and ``texture_map.png``, as the
    YCB download has them, made from the shipped mesh (moved by ``shift_m``) with planar UVs."""
    from PIL import Image

    from generator.geometry import meshes

    mesh = trimesh.load(meshes.ycb_mesh_path(name), force="mesh")
    folder = root / name / "google_16k"
    folder.mkdir(parents=True)
    vertices = np.asarray(mesh.vertices) + shift_m
    uv = (vertices[:, :2] - vertices[:, :2].min(axis=0)) / np.ptp(vertices[:, :2], axis=0)
    lines = ["mtllib textured.mtl", "usemtl material_0"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines += [f"vt {u:.6f} {v:.6f}" for u, v in uv]
    lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in np.asarray(mesh.faces) + 1]
    (folder / "textured.obj").write_text("\n".join(lines) + "\n")
    (folder / "textured.mtl").write_text("newmtl material_0\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nmap_Kd texture_map.png\n")
    Image.new("RGB", (8, 8), TEXTURE_RGB).save(folder / "texture_map.png")
    return folder / "textured.obj"


# --- a YCB download -----------------------------------------------------------------------------------

def test_a_ycb_download_class_keeps_the_shipped_labels_and_renders_its_texture(tmp_path):
    from generator.geometry import meshes

    write_ycb_download(tmp_path / "ycb", "003_cracker_box")
    write_ycb_download(tmp_path / "ycb", "005_tomato_soup_can")
    raw = {**TINY_CONFIG, "dataset": {**TINY_CONFIG["dataset"], "scenes": 1},
           "camera": {**TINY_CONFIG["camera"], "distance_m": [0.6, 0.6]},
           "objects": {"count": [1, 1], "classes": {"003_cracker_box": 1}, "mesh_paths": [str(tmp_path / "ycb")]}}
    config = validate(raw, "ycb download")
    shipped, library = resolve(validate({}, "shipped")), resolve(config)
    dims = {"scale": 1.0}
    for name in ("003_cracker_box", "005_tomato_soup_can"):
        ours, theirs = library.template(name), shipped.template(name)
        # id, keypoints, symmetries, collision, mass, material: all the shipped template's
        assert ours.model_dump(exclude={"render_mesh"}) == theirs.model_dump(exclude={"render_mesh"})
        assert Path(ours.render_mesh.file) == (tmp_path / "ycb" / name / "google_16k" / "textured.obj").resolve()
        assert library.keypoints(name, dims)[1] == pytest.approx(shipped.keypoints(name, dims)[1])
        assert library.symmetry_permutations(name) == shipped.symmetry_permutations(name)
        assert np.array_equal(library.mesh(name, dims).vertices, shipped.mesh(name, dims).vertices)  # labels, physics
        assert meshes.appearance(library.mesh(name, dims)) is None
        drawn = library.render_mesh(name, dims)  # in the same object frame, with the download's texture
        assert np.abs(drawn.bounds - shipped.mesh(name, dims).bounds).max() < 1e-5
        assert meshes.appearance(drawn).base_color_texture[0, 0, :3].tolist() == list(TEXTURE_RGB)
    assert library.user_classes == ()

    out = tmp_path / "dataset"
    generate_dataset(config, out)
    coco = json.loads((out / "annotations.json").read_text())
    category = next(c for c in coco["categories"] if c["name"] == "003_cracker_box")
    assert category["id"] == 103 and category["keypoints"] == list(shipped.template("003_cracker_box").keypoints)
    seen = 0
    for image in coco["images"]:
        rgb, instance = read_rgb_png(out / image["file_name"]), read_instance_png(out / image["instance_file"])
        if (instance == 1).sum() < 30:
            continue
        colour = rgb[instance == 1].astype(float).mean(axis=0)
        assert colour[1] > 1.3 * max(colour[0], colour[2]), colour  # the texture's green, not the template's red
        seen += 1
    assert seen >= 1
    # the BOP model is the drawn scan with its texture, about the shipped mesh's bounding-box centre
    from generator.exports.bop import export_bop

    export_bop(out, tmp_path / "bop")
    model = (tmp_path / "bop" / "models" / "obj_000103.ply").read_text()
    assert "comment TextureFile obj_000103.png" in model
    assert read_rgb_png(tmp_path / "bop" / "models" / "obj_000103.png")[0, 0].tolist() == list(TEXTURE_RGB)


def test_a_download_mesh_in_another_frame_is_refused_in_one_line(tmp_path):
    obj = write_ycb_download(tmp_path / "ycb", "003_cracker_box", shift_m=(0.0, 0.03, 0.0))
    config = validate({"objects": {"classes": {"003_cracker_box": 1}, "mesh_paths": [str(tmp_path / "ycb")]}}, "x")
    with pytest.raises(ConfigError) as refused:
        resolve(config)
    message = str(refused.value)
    assert "\n" not in message and str(obj.resolve()) in message and "003_cracker_box.stl" in message
    assert "frame" in message


# --- distractors --------------------------------------------------------------------------------------

def _recipe(raw: dict, scene_id: int = 0):
    config = validate(raw, "distractors")
    return sample_scene_recipe(config, resolve(config), scene_id)


def _named_size(shape: str, d: dict) -> tuple[float, float, float]:
    """Outer size (x, y, z) of an upright distractor, from the dimensions its record names."""
    if shape == "box":
        return d["length_m"], d["width_m"], d["height_m"]
    if shape in ("cylinder", "plate"):
        return 2 * d["radius_m"], 2 * d["radius_m"], d["height_m"]
    if shape == "sphere":
        return (2 * d["radius_m"],) * 3
    across = 2 * (d["major_radius_m"] + d["minor_radius_m"])  # torus: the tube's outer edge, either way
    return across, across, 2 * d["minor_radius_m"]


def test_distractors_change_only_the_distractor_part_of_a_recipe():
    base = {"objects": {"count": [6, 6]}}
    for extra in ({}, {"random_textures": True}):
        plain = _recipe({**base, "render": extra})
        busy = _recipe({**base, "render": {**extra, "distractors": [6, 8]}})
        record = busy.to_dict()
        distractors = record.pop("distractors")
        assert record == plain.to_dict() and "distractors" not in plain.to_dict()
        assert 3 <= len(distractors) <= 8
        assert busy.to_dict() == _recipe({**base, "render": {**extra, "distractors": [6, 8]}}).to_dict()  # seeded
        half = np.array([busy.bin.outer_length_m, busy.bin.outer_width_m]) / 2
        for d in busy.distractors:
            mesh = d.mesh()
            assert d.position[2] == pytest.approx(-mesh.bounds[0, 2], abs=1e-6)  # standing on the table (z = 0)
            radius = np.linalg.norm(mesh.vertices[:, :2], axis=1).max()
            assert (np.abs(d.position[:2]) > half + radius).any()  # its footprint clears the bin's
            # the mesh drawn is the size the record names, centred on its position
            assert np.allclose(mesh.extents, _named_size(d.shape, d.dimensions), rtol=0.01)
            assert np.allclose(mesh.bounds.mean(axis=0), 0.0, atol=1e-6)
            assert (d.material.pattern in RANDOM_TEXTURES) == bool(extra)
        for a in busy.distractors:
            for b in busy.distractors:
                if a is not b:  # apart: centres further than the two footprint radii
                    ra, rb = (np.linalg.norm(x.mesh().vertices[:, :2], axis=1).max() for x in (a, b))
                    assert np.linalg.norm(np.subtract(a.position[:2], b.position[:2])) > ra + rb


def test_distractors_stand_on_the_table_outside_the_bin_unlabelled(tmp_path):
    raw = {**TINY_CONFIG, "dataset": {**TINY_CONFIG["dataset"], "scenes": 1},
           "camera": {**TINY_CONFIG["camera"], "elevation_deg": [60, 70], "distance_m": [1.2, 1.3]},
           "objects": {"count": [3, 3]}, "render": {**TINY_CONFIG["render"], "distractors": [5, 5], "random_textures": True}}
    out = tmp_path / "dataset"
    generate_dataset(validate(raw, "distractors"), out)
    scene = json.loads(next(out.glob("scenes/*/scene.json")).read_text())
    distractors = scene["recipe"]["distractors"]
    assert len(distractors) >= 3
    coco = json.loads((out / "annotations.json").read_text())
    on_top = 0
    for image in coco["images"]:
        K, T = np.array(image["camera"]["K"]), np.array(image["camera"]["T_cam_from_world"])
        instance, depth = read_instance_png(out / image["instance_file"]), read_depth_exr(out / image["depth_file"])
        for d in distractors:
            top = np.array(d["position"]) * [1, 1, 2]  # the centre of its top face (it is centred, standing on z = 0)
            cam = T[:3, :3] @ top + T[:3, 3]
            col, row = (int(c) for c in (K @ cam)[:2] / cam[2])
            if not (0 <= col < instance.shape[1] and 0 <= row < instance.shape[0]):
                continue
            assert instance[row, col] == 0  # scene, like the table
            # the surface seen there, back through depth and K into the world, is above the table plane
            seen = np.linalg.inv(T) @ np.append(depth[row, col] * np.linalg.inv(K) @ [col + 0.5, row + 0.5, 1.0], 1.0)
            assert seen[2] > 0.002
            on_top += np.linalg.norm(seen[:2] - top[:2]) < 0.03 and abs(seen[2] - top[2]) < 0.03
    assert on_top >= len(distractors)  # each seen where the recipe put it, on average once per view or more
