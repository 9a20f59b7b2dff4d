"""What the depth-sensor table (``generator.sensors.DEPTH_SENSORS``) holds of a model, what its measure
function is given, and the config sections every model shares (pure numpy, imports no model)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from pydantic import Field, model_validator

from generator.schema import FloatRange, Section

# A model's files of each view: record key -> file name (the view id goes before the suffix).
MEASURED_FILES = {"sensor_depth": "depth_sensor.exr"}
INFRARED_FILES = {"infrared_left": "infrared_left.png", "infrared_right": "infrared_right.png"}


class DepthRange(Section):
    """The working range, which every model has (the first of its fields after ``model``)."""

    range_m: FloatRange = Field((0.3, 4.0), description="depths outside this range return nothing (0)")

    @model_validator(mode="after")
    def _starts_above_zero(self):
        if self.range_m[0] <= 0:
            raise ValueError("range_m must start above 0")
        return self


@dataclass(frozen=True)
class SensorView:
    """One view as a depth sensor measures it, on the pinhole canvas the view was rendered with."""

    depth: np.ndarray  # (H, W) ground-truth planar depth in metres, 0 = no hit
    instance_map: np.ndarray  # (H, W) instance ids, 0 = no object
    K: np.ndarray
    T_cam_from_world: np.ndarray
    meshes: dict  # instance_id -> world-frame mesh of each object in the bin
    bin_mesh: object
    transparent_ids: list[int]  # objects of a material the sensor's light passes through
    metal_ids: list[int]  # objects of a material that mirrors it
    infrared: tuple[np.ndarray, np.ndarray] | None  # the backend's (left, right) pair, for a model that needs it
    rng: np.random.Generator  # the view's own sensor stream


def simulated_depth_note(model: str) -> str:
    """What an export says of a simulated sensor's depth."""
    return f"binsynth's simulated depth camera (sensor.depth.model {model}), 0 = no return"


@dataclass(frozen=True)
class DepthSensor:
    """One entry of sensor.depth.model."""

    summary: str  # what it is, in the description of sensor.depth.model
    params: type[Section] | None  # its own fields of sensor.depth (DepthSensorConfig inherits them in table order)
    # (the view, sensor.depth) -> (H, W) float32 metres, 0 = no return; None: the ground truth only
    measure: Callable[[SensorView, Any], np.ndarray] | None
    depth_note: str  # what an export says its depth is
    needs_infrared: bool = False  # the backend renders the rectified infrared pair (stereo_* fields) of each view
    # (sensor.depth, fx, width of the pinhole canvas) -> None, or a ConfigError naming what the camera lacks
    check_camera: Callable[[Any, float, int], None] | None = None

    @property
    def view_files(self) -> dict[str, str]:
        """The files it adds to each view: record key -> file name."""
        return {**(MEASURED_FILES if self.measure else {}), **(INFRARED_FILES if self.needs_infrared else {})}
