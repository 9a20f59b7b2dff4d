"""The Blender seam: what a backend does (``Backend``) and the plain records it passes across,
numpy arrays and numbers only."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Iterator, Protocol

import numpy as np

if TYPE_CHECKING:
    from generator.config import Config
    from generator.library import Library
    from generator.recipe import SceneRecipe
    from generator.render_device import RenderDevice


class SceneError(RuntimeError):
    """A scene that cannot be produced (e.g. every object fell out of the bin)."""


class UnsettledScene(SceneError):
    """A wave that did not come to rest within its frames and re-drops: the scene is skipped, never
    rendered. ``waves`` holds the settle record up to and including that wave."""

    def __init__(self, message: str, waves: list[dict], seconds: float):
        super().__init__(message)
        self.waves = waves
        self.seconds = seconds


class SceneSkippedWarning(UserWarning):
    """A scene left out of the dataset, with the reason (e.g. a pile that would not settle)."""


@dataclass
class PinholeView:
    """The ideal pinhole render a distorted view was remapped from (generator.geometry.lens)."""

    K: np.ndarray
    depth: np.ndarray
    instance_map: np.ndarray


@dataclass
class RenderedView:
    view_id: int
    rgb: np.ndarray  # (H, W, 3) uint8, sRGB
    depth: np.ndarray  # (H, W) float32, planar z in metres, 0 where nothing is hit
    instance_map: np.ndarray  # (H, W) uint16, instance_id per pixel, 0 = no object
    render_seconds: float
    exposure_ev: float = 0.0  # applied to the colour only (camera.exposure)
    pinhole: PinholeView | None = None  # with lens distortion: the undistorted render (depth sensors work on it)
    # sensor.depth.model stereo: the (left, right) infrared pair, linear grey, on the pinhole canvas
    infrared: tuple[np.ndarray, np.ndarray] | None = None
    sensor_seconds: float = 0.0  # rendering the depth sensor's own views
    render_device: dict | None = None  # RenderDevice.record() of what rendered it; None without Cycles


@dataclass
class RemovedObject:
    instance_id: int
    reason: str


@dataclass
class PhysicsResult:
    poses: dict[int, np.ndarray]  # instance_id -> 4x4 T_world_from_object, objects kept in the bin
    removed: list[RemovedObject]
    # per wave: {wave, objects, frames (all frames simulated, re-drops included), settled, redrops, substeps}
    waves: list[dict]
    seconds: float
    # deformable objects kept: instance_id -> (V, 3) world-space vertices of the settled sheet, in
    # the vertex order of ``Library.mesh(template, dimensions)``; their ``poses`` entry is identity
    deformed: dict[int, np.ndarray] = field(default_factory=dict)


@dataclass
class SceneResult:
    physics: PhysicsResult
    views: list[RenderedView] = field(default_factory=list)
    build_seconds: float = 0.0


class Backend(Protocol):
    """What the pipeline asks of a renderer: ``generator.blender.backend`` (the module), or any object
    with these methods (tests run a pure-numpy one)."""

    def build_and_drop(self, recipe: SceneRecipe, config: Config,
                       library: Library) -> tuple[object, PhysicsResult, float]:
        """Build the scene and drop its objects: (the scene ``render_views`` is given, the settled
        poses, build seconds); ``UnsettledScene`` for a pile that does not settle."""

    def render_views(self, scene: object, recipe: SceneRecipe, config: Config,
                     scratch_dir: str) -> Iterator[RenderedView]:
        """The recipe's views of the dropped scene, in order; each with its infrared pair when the
        depth sensor needs one (``generator.sensors.DEPTH_SENSORS``)."""

    def blender_version(self) -> str:
        """What rendered the views, for the manifest."""

    def render_device(self, requested: str) -> RenderDevice | None:
        """The device the views will render on for ``render.device`` ``requested``, asked before any
        work (``ConfigError`` where it cannot be had); None for a backend without Cycles."""
