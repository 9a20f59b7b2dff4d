"""The one containment check every command reads a dataset through: a record naming a file
outside the dataset (an absolute path, a ``..`` walk, a link pointing out, a link loop) is refused
in one line by ``export`` and ``validate`` and nothing is written; on a dataset made without
Blender (the flat backend), so these run in seconds."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from generator import pipeline
from generator.config import validate
from generator.datasets import validate_dataset
from generator.errors import DatasetError
from generator.geometry.camera import project_camera
from generator.io.images import read_instance_png
from generator.library import resolve
from generator.reader import DatasetReader
from tests.test_architecture import FlatBackend
from tests.test_hardening import assert_one_line_error, run_cli

FLAT = {"dataset": {"scenes": 1, "views_per_scene": 1, "seed": 5, "min_visible_pixels": 10},
        "camera": {"width": 64, "height": 48, "elevation_deg": [85, 90]},
        "objects": {"count": [3, 4], "classes": {"box": 1, "can": 1}}}


@pytest.fixture(scope="module")
def flat_dataset(tmp_path_factory):
    config = validate(FLAT, "flat reader test")
    out = tmp_path_factory.mktemp("reader") / "ds"
    pipeline.generate(config, resolve(config), out, backend=FlatBackend())
    assert validate_dataset(out) == []
    return out


def _with_rgb_named(dataset, tmp_path, name_for):
    """A copy of the dataset whose first image's file_name is ``name_for(copy root, outside file)``;
    the outside file is a real PNG, so only the containment check can refuse it."""
    root = tmp_path / "copy"
    shutil.copytree(dataset, root)
    coco = json.loads((root / "annotations.json").read_text(encoding="utf-8"))
    image = coco["images"][0]
    outside = tmp_path / "outside.png"
    shutil.copy(root / image["file_name"], outside)
    image["file_name"] = name_for(root, outside, image["file_name"])
    (root / "annotations.json").write_text(json.dumps(coco), encoding="utf-8")
    return root


def _link_out(root, outside, name):
    (root / name).unlink()
    (root / name).symlink_to(outside)  # the record is unchanged: the file itself leads out
    return name


def _link_loop(root, outside, name):
    (root / name).unlink()
    (root / name).symlink_to(root / name)
    return name


@pytest.mark.parametrize("name_for, refusal", [
    (lambda root, outside, name: str(outside), "not a path inside the dataset"),
    (lambda root, outside, name: "../outside.png", "outside the dataset"),
    (lambda root, outside, name: "scenes/../../outside.png", "outside the dataset"),
    (_link_out, "outside the dataset"),
    (_link_loop, "a link that leads nowhere"),
])
def test_export_and_validate_refuse_a_file_outside_the_dataset(flat_dataset, tmp_path, name_for, refusal):
    root = _with_rgb_named(flat_dataset, tmp_path, name_for)
    for fmt in ("bop", "metagraspnet"):
        assert_one_line_error(*run_cli("export", root, tmp_path / fmt, "--format", fmt), refusal)
        assert not (tmp_path / fmt).exists() and not list(tmp_path.glob(f".{fmt}.*"))
    assert_one_line_error(*run_cli("preview", root, "--out", tmp_path / "pv"), refusal)
    assert not (tmp_path / "pv").exists()
    problems = validate_dataset(root)
    assert any(refusal in p for p in problems), problems
    code, _ = run_cli("validate", root)
    assert code == 1
    with pytest.raises(DatasetError, match=refusal):
        DatasetReader(root).image_files(DatasetReader(root).images[0])


def test_a_link_inside_the_dataset_is_followed(flat_dataset, tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(flat_dataset, root)
    image = DatasetReader(root).images[0]
    moved = root / "scenes" / "elsewhere.png"
    (root / image["file_name"]).rename(moved)
    (root / image["file_name"]).symlink_to(moved)
    assert validate_dataset(root) == []


def test_the_reader_hands_out_what_the_renderer_drew(flat_dataset):
    """Independent of the reader's code: each kept object's posed mesh, projected with the image's
    K and T_cam_from_world, lands on the pixels its instance id holds in the instance map."""
    dataset = DatasetReader(flat_dataset)
    image = dataset.images[0]
    camera = dataset.camera(image)
    instance = read_instance_png(dataset.image_files(image)[2])
    assert instance.shape == (camera.height, camera.width) == (48, 64)
    meshes = dataset.object_meshes(image["scene_id"])
    poses = dataset.poses(image["scene_id"])
    assert set(meshes) == set(poses) == {a["instance_id"] for a in dataset.annotations_by_image[image["id"]]}
    for instance_id, mesh in meshes.items():
        cam_from_object = camera.T_cam_from_world @ poses[instance_id]
        centre = cam_from_object[:3, :3] @ mesh.centroid + cam_from_object[:3, 3]
        u, v = project_camera(camera.K, centre[None])[0]
        # the top-down view sees each object's centre; its pixel belongs to it or an object on top
        assert instance[int(v), int(u)] != 0
        ys, xs = np.nonzero(instance == instance_id)
        assert abs(xs.mean() - u) < 8 and abs(ys.mean() - v) < 8
