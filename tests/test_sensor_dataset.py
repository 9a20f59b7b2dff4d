"""Depth sensors through the whole pipeline (issue 15): files, records, validate, determinism, and
what the sensors measure against the ground truth of the same real render."""

from __future__ import annotations

import json

import numpy as np
import pytest

from generator.config import validate
from generator.datasets import validate_dataset
from generator.io.images import read_depth_exr, read_instance_png
from generator.io.dataset_files import read_scene_record
from tests.conftest import TINY_CONFIG, generate_dataset

CLEAR_AND_METAL = {"clear_bottle": 1, "glass_jar": 1, "can": 1, "box": 1}
ONE_VIEW = {**TINY_CONFIG, "dataset": {**TINY_CONFIG["dataset"], "scenes": 1, "views_per_scene": 1},
            "objects": {**TINY_CONFIG["objects"], "classes": CLEAR_AND_METAL}}


def _config(depth: dict, rgb: dict | None = None):
    return validate({**ONE_VIEW, "sensor": {"depth": depth, "rgb": rgb or {}}}, "sensor test")


@pytest.fixture(scope="module")
def structured_light(tmp_path_factory):
    out = tmp_path_factory.mktemp("sl") / "dataset"
    generate_dataset(_config({"model": "structured_light"}), out)
    return out


def _maps(dataset):
    image = json.loads((dataset / "annotations.json").read_text())["images"][0]
    return (image, read_depth_exr(dataset / image["depth_file"]), read_depth_exr(dataset / image["sensor_depth_file"]),
            read_instance_png(dataset / image["instance_file"]))


def _ids_of(dataset, families):
    record = read_scene_record(dataset, 0)
    return [o["instance_id"] for o in record["recipe"]["objects"] if o["material"]["family"] in families]


def test_structured_light_is_written_validated_and_measures_the_scene(structured_light):
    image, truth, measured, instances = _maps(structured_light)
    assert image["sensor_depth_file"] == "scenes/000000/depth_sensor_000.exr" and image["sensor"] == {
        "depth_model": "structured_light"}
    assert validate_dataset(structured_light) == []
    opaque = (measured > 0) & (truth > 0) & ~np.isin(instances, _ids_of(structured_light, ("clear_plastic", "glass",
                                                                                          "metal", "brushed_metal")))
    error = np.abs(measured - truth)[opaque]
    # ~1 m away: sigma_z about 2 mm plus disparity steps of z^2 / (8 fx b) (13 mm at fx 133 px)
    assert opaque.mean() > 0.5 and np.median(error) < 0.01
    assert 0.002 < ((measured == 0) & (truth > 0)).mean() < 0.5  # shadows and materials leave holes, not everywhere


def test_a_clear_objects_sensor_depth_is_never_its_own_surface(structured_light):
    _, truth, measured, instances = _maps(structured_light)
    clear = np.isin(instances, _ids_of(structured_light, ("clear_plastic", "glass")))
    assert clear.sum() > 20
    returned = clear & (measured > 0)
    # what lies behind the object, at least a few millimetres further, or nothing
    assert (measured[returned] > truth[returned] + 0.003).mean() > 0.95
    assert 0.1 < returned.sum() / clear.sum() < 0.9  # transparent_behind_share 0.5, in patches


def test_the_seed_gives_identical_sensor_outputs(structured_light, tmp_path):
    again = tmp_path / "again"
    generate_dataset(_config({"model": "structured_light"}), again)
    image = _maps(structured_light)[0]
    assert (again / image["sensor_depth_file"]).read_bytes() == (structured_light / image["sensor_depth_file"]).read_bytes()
    other = tmp_path / "other_seed"
    generate_dataset(validate({**ONE_VIEW, "dataset": {**ONE_VIEW["dataset"], "seed": 5},
                               "sensor": {"depth": {"model": "structured_light"}}}, "seed 5"), other)
    assert (other / image["sensor_depth_file"]).read_bytes() != (structured_light / image["sensor_depth_file"]).read_bytes()


def test_stereo_through_the_pipeline_and_registered_through_the_lens(tmp_path):
    """Stereo with a distorted colour camera: the infrared pair is the pinhole it was rendered on, and
    the matched depth is remapped onto the colour image's pixels like the ground truth."""
    out = tmp_path / "stereo"
    generate_dataset(_config({"model": "stereo"}, {"distortion": [-0.2, 0.05, 0.0, 0.0, 0.0]}), out)
    image, truth, measured, instances = _maps(out)
    assert validate_dataset(out) == []
    infrared = image["sensor"]["infrared"]
    assert len(image["infrared_files"]) == 2 and infrared["baseline_m"] == 0.055
    assert infrared["width"] > image["width"] and infrared["K"][0][0] == image["camera"]["K"][0][0]
    matched = (measured > 0) & (truth > 0)
    assert matched.mean() > 0.3
    relative = np.abs(measured - truth)[matched] / truth[matched]
    assert np.median(relative) < 0.05  # 2.5% measured: about 0.2 px of disparity at fx 133 px, 55 mm
    # the rendered dots refract through clear objects: their own surface is hardly ever what is matched
    clear = np.isin(instances, _ids_of(out, ("clear_plastic", "glass")))
    on_surface = clear & (measured > 0) & (np.abs(measured - truth) < 0.005)
    assert clear.sum() > 20 and on_surface.sum() / clear.sum() < 0.15  # 3% measured


def test_a_stereo_search_wider_than_the_image_is_refused_before_anything_is_written():
    from generator.errors import ConfigError

    with pytest.raises(ConfigError, match="leave nothing of a 64 px wide image to match") as error:
        validate({"camera": {"width": 64, "height": 48},
                  "sensor": {"depth": {"model": "stereo", "range_m": [0.05, 4.0]}}}, "c.yaml")
    assert "\n" not in str(error.value)
    # the same search fits the wider pinhole canvas a barrel lens is rendered on
    validate({"camera": {"width": 64, "height": 48}, "sensor": {"depth": {"model": "stereo", "range_m": [0.05, 4.0]},
                                                              "rgb": {"distortion": [-0.3, 0.1, 0, 0, 0]}}}, "c.yaml")

