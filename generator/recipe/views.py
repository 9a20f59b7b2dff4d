"""The viewpoints of a scene: drawn on the configured spherical cap, or an authored scene's camera rig."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from generator.config import Config
from generator.geometry.camera import Intrinsics, intrinsics_from_config, look_at, spherical_cap_position
from generator.library.authored_scene import AuthoredScene
from generator.recipe.bin_params import BinParams


@dataclass(frozen=True)
class View:
    view_id: int
    intrinsics: Intrinsics
    T_world_from_cam: np.ndarray  # 4x4, OpenCV camera frame

    @property
    def T_cam_from_world(self) -> np.ndarray:
        return np.linalg.inv(self.T_world_from_cam)


def sample_view(config: Config, bin_params: BinParams, rng: np.random.Generator, view_id: int) -> View:
    """A viewpoint on the configured spherical cap, looking at the bin floor (with jitter)."""
    cam = config.camera
    look_at_point = np.array([*bin_params.centre_xy(), bin_params.floor_z() + 0.04])
    look_at_point = look_at_point + rng.uniform(-cam.look_at_jitter_m, cam.look_at_jitter_m, 3)
    position = spherical_cap_position(look_at_point, rng.uniform(*cam.elevation_deg), rng.uniform(*cam.azimuth_deg),
                                      rng.uniform(*cam.distance_m))
    return View(view_id, intrinsics_from_config(cam), look_at(position, look_at_point))


def rig_views(config: Config, authored_scene: AuthoredScene) -> list[View]:
    """The authored scene's cameras in turn, one per view."""
    cameras = authored_scene.cameras
    return [View(view_id, intrinsics_from_config(config.camera), cameras[view_id % len(cameras)])
            for view_id in range(config.dataset.views_per_scene)]
