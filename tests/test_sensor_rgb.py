"""The colour camera of issue 15: lens distortion (image and every label through it) and sensor noise.

The distorted views are checked against a second, plain pinhole render of the same scene and view,
looked up through OpenCV's own undistortion, and keypoints against cv2.projectPoints."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from generator.errors import ConfigError
from generator.config import validate
from generator.sensors.rgb import RgbSensorConfig
from generator.sensors.rgb import sensor_image, vignetting_gain
from generator.io.images import read_depth_exr, read_instance_png, read_rgb_png
from generator.io.dataset_files import read_scene_record
from tests.conftest import TINY_CONFIG, generate_dataset

ONE_VIEW = {**TINY_CONFIG, "dataset": {**TINY_CONFIG["dataset"], "scenes": 1, "views_per_scene": 1}}
DIST = [-0.3, 0.1, 0.002, -0.001, 0.0]  # a wide-angle machine-vision lens' barrel distortion
SENSOR = {"noise": True, "vignetting": 0.3, "white_balance_error": 0.05}


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """The same scene and view: pinhole, through the lens, and pinhole with the sensor's noise."""
    root = tmp_path_factory.mktemp("rgb_sensor")
    made = {}
    for name, sensor in (("pinhole", {}), ("lens", {"distortion": DIST}), ("noisy", SENSOR)):
        made[name] = root / name
        generate_dataset(validate({**ONE_VIEW, "sensor": {"rgb": sensor}}, name), made[name])
    return made


def _view(dataset):
    coco = json.loads((dataset / "annotations.json").read_text())
    image = coco["images"][0]
    return coco, image, read_instance_png(dataset / image["instance_file"]), read_depth_exr(dataset / image["depth_file"])


def _undistorted(K, width, height, points=None):
    """Continuous pinhole coordinates of distorted pixel centres (or of ``points``), by cv2.undistortPoints."""
    if points is None:
        u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
        points = np.stack([u, v], axis=-1)
    shape = points.shape
    cv_points = (points.reshape(-1, 1, 2) - 0.5).astype(np.float64)  # OpenCV's pixel centres are integers
    return cv2.undistortPoints(cv_points, K, np.array(DIST), P=K).reshape(shape) + 0.5


def test_distorted_labels_match_a_pinhole_render_seen_through_opencv(datasets):
    _, image, instances, depth = _view(datasets["lens"])
    _, _, plain_instances, plain_depth = _view(datasets["pinhole"])
    assert image["camera"]["dist"] == DIST and image["camera"]["K"] == _view(datasets["pinhole"])[1]["camera"]["K"]
    K, width, height = np.array(image["camera"]["K"]), image["width"], image["height"]
    ideal = _undistorted(K, width, height)
    inside = (ideal[..., 0] >= 0) & (ideal[..., 0] < width) & (ideal[..., 1] >= 0) & (ideal[..., 1] < height)
    rows, cols = (np.clip(np.floor(ideal[..., k]).astype(int), 0, n - 1) for k, n in ((1, height), (0, width)))
    looked_up = plain_instances[rows, cols]
    agree = (instances == looked_up) & inside
    assert inside.mean() > 0.7 and (instances[inside] > 0).any()
    # Only silhouette pixels may differ (each render jitters its first sample within its own pixels).
    assert agree.sum() / inside.sum() > 0.995
    depth_error = np.abs(depth - plain_depth[rows, cols])[agree]
    assert np.median(depth_error) < 1e-4 and np.percentile(depth_error, 99) < 0.002
    # The corners of a barrel-distorted image see past the pinhole image's field: the render covered them.
    assert not inside[0, 0] and depth[0, 0] > 0


def test_distorted_keypoints_are_where_opencv_projects_them_and_the_image_shows_them(datasets):
    from generator.library import resolve

    coco, image, instances, _ = _view(datasets["lens"])
    _, _, plain_instances, _ = _view(datasets["pinhole"])
    config = validate({**ONE_VIEW, "sensor": {"rgb": {"distortion": DIST}}}, "lens")
    library = resolve(config)
    scene = read_scene_record(datasets["lens"], image["scene_id"])
    objects = {o["instance_id"]: o for o in scene["recipe"]["objects"]}
    K = np.array(image["camera"]["K"])
    checked = seen = 0
    for ann in coco["annotations"]:
        obj = objects[ann["instance_id"]]
        points = library.keypoints(obj["template"], obj["dimensions"])[1]
        R, t = np.array(ann["pose"]["R"]), np.array(ann["pose"]["t"])
        expected, _ = cv2.projectPoints(points, cv2.Rodrigues(R)[0], t, K, np.array(DIST))
        triplets = np.array(ann["keypoints"]).reshape(-1, 3)
        labelled = triplets[:, 2] > 0
        np.testing.assert_allclose(triplets[labelled, :2], expected[labelled, 0], atol=1e-3)
        checked += int(labelled.sum())
        shown = triplets[:, 2] == 2
        if shown.any():  # the pinhole render shows this object where the keypoint undistorts to (keypoints
            # sit on corners and rims, so within a pixel)
            ideal = _undistorted(K, image["width"], image["height"], triplets[shown, :2])
            for col, row in np.floor(ideal).astype(int):
                assert (plain_instances[max(row - 1, 0):row + 2, max(col - 1, 0):col + 2] == ann["instance_id"]).any()
            seen += int(shown.sum())
    assert checked >= 10 and seen >= 3


def test_the_colour_sensor_changes_the_colour_and_nothing_else(datasets, tmp_path):
    plain, noisy = datasets["pinhole"], datasets["noisy"]
    coco_plain, coco_noisy = (json.loads((d / "annotations.json").read_text()) for d in (plain, noisy))
    assert coco_plain["annotations"] == coco_noisy["annotations"]
    image = coco_plain["images"][0]
    for key in ("depth_file", "instance_file"):
        assert (plain / image[key]).read_bytes() == (noisy / image[key]).read_bytes()
    a, b = (read_rgb_png(d / image["file_name"]).astype(int) for d in (plain, noisy))
    assert np.abs(a - b).mean() > 0.5
    # the same seed draws the same noise
    again = tmp_path / "again"
    generate_dataset(validate({**ONE_VIEW, "sensor": {"rgb": SENSOR}}, "again"), again)
    assert (again / image["file_name"]).read_bytes() == (noisy / image["file_name"]).read_bytes()


def test_shot_and_read_noise_have_the_configured_statistics():
    cfg = RgbSensorConfig(noise=True, full_well_e=4000.0, read_noise_e=20.0)
    K = np.array([[100.0, 0, 100], [0, 100, 100], [0, 0, 1]])
    for level in (0.02, 0.2, 0.7):
        flat = np.full((200, 200, 3), level, np.float32)
        out = sensor_image(flat, K, cfg, np.random.default_rng(1))
        expected = np.sqrt(level * cfg.full_well_e + cfg.read_noise_e ** 2) / cfg.full_well_e
        assert abs(out.mean() - level) < 3 * expected / 200
        assert abs(out.std() / expected - 1) < 0.03
    # light beyond the full well is lost: a clipped pixel reads full scale (plus read noise) at most
    bright = sensor_image(np.full((100, 100, 3), 3.0, np.float32), K, cfg, np.random.default_rng(2))
    assert bright.mean() == pytest.approx(1.0, abs=0.002)
    again = sensor_image(flat, K, cfg, np.random.default_rng(1))
    assert np.array_equal(again, sensor_image(flat, K, cfg, np.random.default_rng(1)))


def test_vignetting_and_white_balance_error():
    K = np.array([[80.0, 0, 60], [0, 80, 40], [0, 0, 1]])
    gain = vignetting_gain(80, 120, K, 0.3)
    assert gain.max() == pytest.approx(1.0, abs=1e-3) and gain.min() == pytest.approx(0.7, abs=1e-9)
    assert gain[0, 0] == pytest.approx(0.7, abs=0.01)  # the corner, farthest from the principal point
    cfg = RgbSensorConfig(white_balance_error=0.1)
    out = sensor_image(np.full((4, 4, 3), 0.5, np.float32), K, cfg, np.random.default_rng(3))
    gains = out[0, 0] / 0.5
    assert gains[1] == pytest.approx(1.0) and all(0.9 <= g <= 1.1 for g in gains) and gains[0] != gains[2]


def test_impossible_lenses_and_sensor_models_are_refused_in_one_line():
    with pytest.raises(ConfigError, match="folds back inside the image") as error:
        validate({"sensor": {"rgb": {"distortion": [-0.9, 0, 0, 0, 0]}}}, "c.yaml")
    assert "\n" not in str(error.value)
    with pytest.raises(ConfigError, match="need camera.view_transform standard"):
        validate({"camera": {"view_transform": "agx"}, "sensor": {"rgb": {"noise": True}}}, "c.yaml")
    with pytest.raises(ConfigError, match="sensor.rgb.distortion"):
        validate({"sensor": {"rgb": {"distortion": [0.1, 0.2]}}}, "c.yaml")
