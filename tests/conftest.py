"""Shared fixtures: one tiny real dataset (real bpy, real Cycles) reused by the integration tests."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parent.parent

# Tiny but real: 2 scenes x 2 views at 160x120, 1 sample, few objects so the floor shows.
TINY_CONFIG = {
    "dataset": {"scenes": 2, "views_per_scene": 2, "seed": 7, "min_visible_pixels": 10},
    "camera": {"width": 160, "height": 120, "elevation_deg": [70, 90], "distance_m": [0.9, 1.0]},
    "objects": {"count": [5, 7]},
    "render": {"samples": 1, "denoiser": "none", "max_bounces": 2},
}


def generate_dataset(config, out: Path, **options):
    """The pipeline as the CLI runs it: resolve the config, then generate with the Blender backend."""
    from generator import pipeline
    from generator.blender import backend
    from generator.library import resolve

    return pipeline.generate(config, resolve(config), out, backend=backend, **options)


@pytest.fixture(scope="session")
def tiny_config_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("config") / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY_CONFIG), encoding="utf-8")
    return path


@pytest.fixture(scope="session")
def dataset(tmp_path_factory, tiny_config_file) -> Path:
    """Generated in this process through the pipeline API."""
    from generator.config import load_config

    out = tmp_path_factory.mktemp("ds") / "dataset"
    generate_dataset(load_config(tiny_config_file), out)
    return out


# The same tiny setup with YCB meshes, concave ones (convex decompositions) among them.
YCB_CONFIG = {**TINY_CONFIG, "dataset": {**TINY_CONFIG["dataset"], "scenes": 1},
              "objects": {"count": [6, 8], "classes": {name: 1 for name in (
                  "025_mug", "024_bowl", "019_pitcher_base", "035_power_drill", "037_scissors", "003_cracker_box",
                  "011_banana", "005_tomato_soup_can")}}}


@pytest.fixture(scope="session")
def ycb_dataset(tmp_path_factory) -> Path:
    from generator.config import validate

    out = tmp_path_factory.mktemp("ds_ycb") / "dataset"
    generate_dataset(validate(YCB_CONFIG, "ycb test config"), out)
    return out


@pytest.fixture(params=["dataset", "ycb_dataset"])
def any_dataset(request) -> Path:
    """Each label test runs on the procedural and on the YCB dataset."""
    return request.getfixturevalue(request.param)


@pytest.fixture(scope="session")
def dataset_via_cli(tmp_path_factory, tiny_config_file) -> Path:
    """The same config generated again, in a separate process, through the CLI."""
    out = tmp_path_factory.mktemp("ds_cli") / "dataset"
    result = subprocess.run(
        [sys.executable, "-m", "generator", "generate", "--config", str(tiny_config_file), "--out", str(out),
         "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=600,
    )
    assert result.returncode == 0, result.stderr
    return out


def read_json(path: Path):
    return json.loads(Path(path).read_text(encoding="utf-8"))
