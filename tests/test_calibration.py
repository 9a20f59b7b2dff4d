"""Calibration files (ROS camera_info, OpenCV FileStorage): loading, refusals, rendering with them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from generator.geometry.calibration import load_calibration
from generator.geometry.camera import CalibratedIntrinsics, intrinsics_from_config
from generator.config import CameraConfig, ConfigError, load_config, validate

DATA = Path(__file__).resolve().parent / "data" / "calibration"
ROS = DATA / "ros_camera_info.yaml"
OPENCV = DATA / "opencv_calibration.yml"


def _K(fx, fy, cx, cy):
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=float)


def test_ros_camera_info_loads():
    cal = load_calibration(ROS)
    assert (cal.file, cal.model, cal.width, cal.height) == ("ros_camera_info.yaml", "plumb_bob", 640, 480)
    assert (cal.fx, cal.fy, cal.cx, cal.cy) == (615.3, 615.7, 322.1, 238.9)


def test_opencv_yaml_loads():
    cal = load_calibration(OPENCV)
    assert (cal.file, cal.model, cal.width, cal.height) == ("opencv_calibration.yml", "plumb_bob", 320, 240)
    assert (cal.fx, cal.fy, cal.cx, cal.cy) == (262.41, 269.87, 158.73, 121.31)


@pytest.mark.parametrize("suffix, coefficients, model", [
    (".yml", 5, "plumb_bob"), (".xml", 5, "plumb_bob"), (".xml", 8, "rational_polynomial"), (".yaml", 0, "pinhole"),
])
def test_files_written_by_cv2_filestorage_load(tmp_path, suffix, coefficients, model):
    import cv2

    K = _K(600.5, 598.25, 330.75, 241.5)
    path = tmp_path / f"calib{suffix}"
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    storage.write("image_width", 640)
    storage.write("image_height", 480)
    storage.write("camera_matrix", K)
    if coefficients:
        storage.write("distortion_coefficients", np.zeros((coefficients, 1)))
    storage.release()
    cal = load_calibration(path)
    assert (cal.width, cal.height, cal.model) == (640, 480, model)
    assert (cal.fx, cal.fy, cal.cx, cal.cy) == (600.5, 598.25, 330.75, 241.5)


ROS_TEXT = ROS.read_text(encoding="utf-8")
OPENCV_TEXT = OPENCV.read_text(encoding="utf-8")
OPENCV_ZERO_DIST = "data: [ 0., 0., 0., 0., 0. ]"


@pytest.mark.parametrize("name, text, expected", [
    ("dist.yaml", ROS_TEXT.replace("data: [0, 0, 0, 0, 0]", "data: [-0.05, 0.01, 0, 0, 0, 0.2, 0, 0]")
     .replace("plumb_bob", "rational_polynomial").replace("cols: 5", "cols: 8"),
     "distortion coefficients [-0.05, 0.01, 0.0, 0.0, 0.0, 0.2, 0.0, 0.0]: binsynth models k1 k2 p1 p2 k3 "
     "(Brown-Conrady); the terms after k3 must be zero"),
    ("fisheye.yaml", ROS_TEXT.replace("plumb_bob", "equidistant"),
     "'equidistant' (fisheye) is not supported"),
    ("model.yaml", ROS_TEXT.replace("plumb_bob", "radtan_magic"), "unknown distortion_model 'radtan_magic'"),
    ("nowidth.yaml", ROS_TEXT.replace("image_width: 640\n", ""), "ROS camera_info has no image_width"),
    ("count.yaml", ROS_TEXT.replace("238.9, 0, 0, 1]", "238.9, 0, 0]"), "camera_matrix: data has 8 values"),
    ("skew.yaml", ROS_TEXT.replace("[615.3, 0, 322.1", "[615.3, 0.4, 322.1"), "skew 0.4"),
    ("row3.yaml", ROS_TEXT.replace("0, 0, 1]\ndistortion", "0, 0, 2]\ndistortion"), "must have the form"),
    ("size.yaml", ROS_TEXT.replace("image_height: 480", "image_height: 0"), "image_height must be an integer"),
    ("nok.yml", OPENCV_TEXT.replace("camera_matrix:", "camera_matrx:"), "OpenCV calibration has no camera_matrix"),
    ("noheight.yml", OPENCV_TEXT.replace("image_height: 240\n", ""), "OpenCV calibration has no image_height"),
    ("three.yml", OPENCV_TEXT.replace("rows: 5", "rows: 3").replace(OPENCV_ZERO_DIST, "data: [ 0., 0., 0. ]"),
     "distortion_coefficients has 3 values"),
    ("broken.yml", "%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: [3\n", "invalid OpenCV FileStorage file"),
    ("other.yaml", "dataset:\n  scenes: 3\n", "not a camera calibration"),
    ("bad.yaml", "image_width: [640\n", "invalid YAML at line"),
])
def test_bad_calibration_files_are_refused_in_one_line(tmp_path, name, text, expected):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as error:
        load_calibration(path)
    message = str(error.value)
    assert message.startswith(f"{path}: ") and "\n" not in message
    assert expected in message


def test_missing_calibration_file(tmp_path):
    with pytest.raises(ConfigError, match=r"missing\.yaml: calibration file not found$"):
        load_calibration(tmp_path / "missing.yaml")


def _config_file(tmp_path, camera: dict) -> Path:
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump({"camera": camera}), encoding="utf-8")
    return path


def test_calibration_sets_resolution_and_K_and_the_resolved_config_reloads(tmp_path):
    config = load_config(_config_file(tmp_path, {"calibration": str(ROS)}))
    cam = config.camera
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (640, 480, 615.3, 615.7, 322.1, 238.9)
    intr = intrinsics_from_config(cam)
    assert isinstance(intr, CalibratedIntrinsics)
    assert (intr.calibration.file, intr.calibration.model) == ("ros_camera_info.yaml", "plumb_bob")
    np.testing.assert_array_equal(intr.K, _K(615.3, 615.7, 322.1, 238.9))
    # the saved config names the file and its values: loading it again gives the same config
    saved = tmp_path / "saved.yaml"
    saved.write_text(yaml.safe_dump(config.to_dict(), sort_keys=False), encoding="utf-8")
    assert load_config(saved) == config
    # an explicit value equal to the file's is no conflict
    assert load_config(_config_file(tmp_path, {"calibration": str(ROS), "width": 640, "fx": 615.3})) == config


@pytest.mark.parametrize("key, value", [("width", 320), ("fx", 600.0), ("cy", 240)])
def test_a_value_that_contradicts_the_calibration_is_refused(tmp_path, key, value):
    path = _config_file(tmp_path, {"calibration": str(ROS), key: value})
    with pytest.raises(ConfigError) as error:
        load_config(path)
    message = str(error.value)
    assert "\n" not in message and f"camera.{key} is {value!r}" in message and str(ROS) in message
    # the same through --set
    with pytest.raises(ConfigError, match=f"camera.{key} is"):
        load_config(_config_file(tmp_path, {"calibration": str(ROS)}), [f"camera.{key}={value}"])


def test_a_bad_calibration_file_stops_config_loading_in_one_line(tmp_path):
    bad = tmp_path / "cam.yaml"
    bad.write_text(ROS_TEXT.replace("plumb_bob", "equidistant"), encoding="utf-8")
    with pytest.raises(ConfigError) as error:
        load_config(_config_file(tmp_path, {"calibration": str(bad)}))
    message = str(error.value)
    assert f"{bad}: distortion_model 'equidistant'" in message and "\n" not in message


@pytest.mark.parametrize("fmt", ["ros", "opencv"])
def test_a_calibration_files_distortion_becomes_the_lens(tmp_path, fmt):
    """A calibrated lens is rendered, not refused: its k1 k2 p1 p2 k3 fill sensor.rgb.distortion (OpenCV's 4-term
    vector gets k3 = 0); a different explicit distortion is a conflict, the same one is accepted."""
    if fmt == "ros":
        text, expected = ROS_TEXT.replace("data: [0, 0, 0, 0, 0]", "data: [-0.05, 0.01, 0.001, -0.002, 0.003]"), \
            [-0.05, 0.01, 0.001, -0.002, 0.003]
    else:
        text, expected = OPENCV_TEXT.replace(OPENCV_ZERO_DIST, "data: [ 0.1, -0.02, 0., 0.001 ]").replace(
            "rows: 5", "rows: 4"), [0.1, -0.02, 0.0, 0.001, 0.0]
    path = tmp_path / ("cam.yaml" if fmt == "ros" else "cam.yml")
    path.write_text(text, encoding="utf-8")
    config = load_config(_config_file(tmp_path, {"calibration": str(path)}))
    assert list(config.sensor.rgb.distortion) == expected
    same = _config_file(tmp_path, {"calibration": str(path)})
    assert list(load_config(same, [f"sensor.rgb.distortion={expected}"]).sensor.rgb.distortion) == expected
    with pytest.raises(ConfigError, match="sensor.rgb.distortion is .* but calibration file"):
        load_config(same, ["sensor.rgb.distortion=[0, 0, 0, 0, 0.1]"])


def test_without_a_calibration_file_nothing_changes():
    from generator.library import resolve
    from generator.recipe import sample_scene_recipe

    config = validate({"camera": {"fx": 300.0, "fy": 299.0}}, "test")
    assert config.camera.calibration is None
    # a recipe's views record the config's own numbers (principal point at the centre), and nothing else
    recipe = sample_scene_recipe(config, resolve(config), 0).to_dict()
    for view in recipe["views"]:
        assert view["intrinsics"] == {"width": 640, "height": 480, "fx": 300.0, "fy": 299.0, "cx": 320.0, "cy": 240.0}
        assert view["K"] == [[300.0, 0.0, 320.0], [0.0, 299.0, 240.0], [0.0, 0.0, 1.0]]
    # the default camera: a 4 mm lens on a 4.8 mm wide sensor, 640 pixels across
    default = dataclasses.asdict(intrinsics_from_config(CameraConfig()))
    assert default == pytest.approx({"width": 640, "height": 480, "fx": 640 * 4 / 4.8, "fy": 640 * 4 / 4.8,
                                     "cx": 320.0, "cy": 240.0})
    assert "calibration" not in validate({}, "test").to_dict()["camera"]  # saved configs stay as they were


@pytest.mark.parametrize("path, K", [
    (ROS, _K(615.3, 615.7, 322.1, 238.9)),  # the real 640 x 480 camera
    (OPENCV, _K(262.41, 269.87, 158.73, 121.31)),  # fy > fx
], ids=["ros", "opencv"])
def test_calibration_files_render_and_depth_reprojects_across_views(tmp_path, path, K):
    from tests.test_camera import assert_views_agree, generate_with_camera

    out, config = generate_with_camera(tmp_path, {"calibration": str(path)}, views=2)
    images = assert_views_agree(out, K)
    cal = load_calibration(path)
    for image in images:
        assert (image["width"], image["height"]) == (cal.width, cal.height)
        assert image["camera"]["calibration"] == {"file": path.name, "model": "plumb_bob"}
