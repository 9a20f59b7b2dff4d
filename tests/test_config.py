"""Config validation: every bad input stops the run with one line naming file, key and problem."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

from generator.config import Config, ConfigError, describe_defaults, load_config
from generator.library import resolve
from tests.conftest import REPO


def write(tmp_path, data) -> str:
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data, encoding="utf-8")
    return str(path)


@pytest.mark.parametrize("data, key, expected", [
    ({"dataset": {"scenez": 3}}, "dataset.scenez", "unknown key"),
    ({"camra": {}}, "camra", "unknown key"),
    ({"camera": {"width": "wide"}}, "camera.width", "valid integer"),
    ({"dataset": {"scenes": 0}}, "dataset.scenes", "greater than or equal to 1"),
    ({"camera": {"distance_m": [2.0, 1.0]}}, "camera.distance_m", "low > high"),
    ({"camera": {"elevation_deg": [10, 120]}}, "camera", "elevation_deg must lie in (0, 90]"),
    ({"objects": {"classes": {"teapot": 1}}}, "objects.classes", "unknown template 'teapot'"),
    ({"objects": {"count": [0, 0]}}, "objects", "empty bin"),
    ({"render": {"denoiser": "optix"}}, "render.denoiser", "openimagedenoise"),
    ({"lighting": {"hdri": ["moon"]}}, "lighting", "unknown HDRI 'moon'"),
    ({"bin": {"corner_radius_m": 0.5}}, "bin", "corner_radius_m"),
    # values that once passed and corrupted a dataset: NaN, infinities, negatives, impossible ranges
    ({"camera": {"cx": float("nan")}}, "camera.cx", "finite number"),
    ({"camera": {"cy": -3.0}}, "camera", "cy must lie inside the image"),
    ({"camera": {"distance_m": [-1.0, 1.0]}}, "camera", "distance_m must be larger than clip_start_m"),
    ({"camera": {"azimuth_deg": [0.0, float("inf")]}}, "camera.azimuth_deg.1", "finite number"),
    ({"camera": {"clip_start_m": 0.5, "clip_end_m": 0.1}}, "camera", "clip_end_m must be larger than distance_m"),
    ({"camera": {"clip_end_m": 1.0}}, "camera", "clip_end_m must be larger than distance_m"),
    ({"objects": {"spawn_gap_m": float("inf")}}, "objects.spawn_gap_m", "finite number"),
    ({"objects": {"classes": {"box": float("nan")}}}, "objects.classes.box", "finite number"),
    ({"objects": {"classes": {"box": float("inf")}}}, "objects.classes.box", "finite number"),
    ({"objects": {"count": [1, 1000]}}, "objects", "count must be at most 999"),
    ({"bin": {"color": [0.5, float("nan"), 0.1]}}, "bin.color.1", "finite number"),
    ({"bin": {"color": [1.5, 0.2, 0.1]}}, "bin.color.0", "less than or equal to 1"),
    ({"lighting": {"area_power_w": [-10.0, 5.0]}}, "lighting", "area_power_w must be positive"),
    ({"lighting": {"area_lights": [-1, 2]}}, "lighting", "area_lights must lie in [0, 16]"),
    ({"lighting": {"area_lights": [0, 0], "hdri_strength": [0.0, 0.0]}}, "lighting", "every image would be black"),
    ({"physics": {"friction": float("nan")}}, "physics.friction", "finite number"),
])
def test_bad_config_names_file_key_and_problem(tmp_path, data, key, expected):
    path = write(tmp_path, data)
    with pytest.raises(ConfigError) as info:
        resolve(load_config(path), path)  # the schema's own checks, then what the config points at
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: {key}")
    assert expected in message


def test_invalid_yaml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match=r"invalid YAML at line \d+"):
        load_config(write(tmp_path, "dataset:\n  scenes: [1\n"))
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "nope.yaml")


def test_overrides_are_typed_and_validated(tmp_path):
    path = write(tmp_path, {"dataset": {"scenes": 2}})
    config = load_config(path, ["dataset.scenes=5", "camera.elevation_deg=[60, 80]", "render.light_tree=true"])
    assert config.dataset.scenes == 5
    assert config.camera.elevation_deg == (60.0, 80.0)
    assert config.render.light_tree is True
    with pytest.raises(ConfigError, match=r"render.samplez: unknown key"):
        load_config(path, ["render.samplez=4"])
    with pytest.raises(ConfigError, match="expected key.path=value"):
        load_config(path, ["render.samples"])


def test_every_field_has_a_documented_default():
    text = describe_defaults()
    for line in text.splitlines():
        if not line.rstrip().endswith(":"):
            assert "#" in line and not line.endswith("# None"), line
    defaults = Config()
    assert f"  samples: {defaults.render.samples}  #" in text
    assert f"  relation_min_pixels: {defaults.labels.relation_min_pixels}  #" in text


def test_shipped_configs_validate():
    for path in (REPO / "render_configs").glob("*.yaml"):
        load_config(path)


def test_cli_reports_config_error_in_one_line_before_any_work(tmp_path):
    path = write(tmp_path, {"objects": {"count": "many"}})
    out = tmp_path / "out"
    result = subprocess.run([sys.executable, "-m", "generator", "generate", "--config", path, "--out", str(out)],
                            cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "objects.count" in lines[0] and path in lines[0]
    assert not out.exists()


def test_blender_entry_script_forwards_arguments_after_double_dash():
    result = subprocess.run([sys.executable, "blender_entry.py", "--background", "--", "config-docs"],
                            cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "views_per_scene" in result.stdout
