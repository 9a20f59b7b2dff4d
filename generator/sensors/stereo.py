"""Active-stereo depth (pure numpy + OpenCV): a rectified infrared pair matched by semi-global matching.

The pair comes from ``generator.blender.stereo.render_ir_pair`` (left = the colour camera, right =
``stereo_baseline_m`` along its +x axis, same K). The depth keeps what a real matcher gets wrong:
holes where the views do not see the same surface (occlusion bands beside objects, the left border
with no partner column) or where texture gives no unique match, and streaks at depth edges.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from pydantic import Field, field_validator

from generator.errors import ConfigError
from generator.schema import Section
from generator.sensors.measurement import SensorView

IR_WHITE = 230  # the left view's 99th percentile maps here (an auto-exposed IR camera, a little headroom)
EXPOSURE_PERCENTILE = 99.0
SPECKLE_WINDOW_PX_AT_VGA = 100  # blobs smaller than this (scaled with the image area) are removed
SPECKLE_RANGE_PX = 2  # ... where their disparity varies by at most this
LR_MAX_DIFF_PX = 1  # left-right consistency check
PRE_FILTER_CAP = 63


class StereoConfig(Section):
    """Defaults after Intel RealSense D415-class active stereo (55 mm baseline)."""

    stereo_baseline_m: float = Field(0.055, gt=0, le=1, description="right camera offset along the camera's +x axis")
    stereo_pattern: bool = Field(True, description="project a random-dot pattern from the camera (active stereo)")
    stereo_samples: int = Field(4, ge=1, le=4096, description="Cycles samples of each infrared view (on Blender 4.5, "
                                                               "more than render.samples changes the noise of "
                                                               "later colour renders)")
    stereo_block_size: int = Field(5, ge=1, le=31, description="StereoSGBM block size (odd)")
    stereo_uniqueness: int = Field(10, ge=0, le=100, description="StereoSGBM uniqueness ratio in percent")

    @field_validator("stereo_block_size")
    @classmethod
    def _odd_block(cls, value):
        if value % 2 == 0:
            raise ValueError("stereo_block_size must be odd")
        return value


def measure(view: SensorView, cfg) -> np.ndarray:
    """The table's measure function (``generator.sensors.DEPTH_SENSORS``). The infrared renders already
    refract the dots through glass and mirror them off metal, so the matcher fails there by itself: the
    material response of the structured-light model would count it twice."""
    return stereo_depth(*view.infrared, view.K, cfg.stereo_baseline_m, cfg)


def check_camera(cfg, fx: float, width: int) -> None:
    """The table's camera check: the disparity search must leave columns of the pinhole canvas to match."""
    checked_disparity_range(fx, cfg.stereo_baseline_m, cfg.range_m, width)


def disparity_range(fx: float, baseline_m: float, range_m: tuple[float, float]) -> tuple[int, int]:
    """(minDisparity, numDisparities) that cover depths range_m: fx * b / z, numDisparities a
    multiple of 16 as StereoSGBM requires."""
    near, far = range_m
    min_d = int(math.floor(fx * baseline_m / far))
    max_d = int(math.ceil(fx * baseline_m / near))
    return min_d, 16 * int(math.ceil((max_d - min_d + 1) / 16))


def checked_disparity_range(fx: float, baseline_m: float, range_m: tuple[float, float], width: int) -> tuple[int, int]:
    """``disparity_range``, refused in one line when the search leaves no column of a ``width`` px image."""
    min_d, num_d = disparity_range(fx, baseline_m, range_m)
    if min_d + num_d >= width:
        raise ConfigError(f"stereo: disparities up to {min_d + num_d} px (fx {fx:.0f} px, baseline {baseline_m} m, "
                          f"near limit {range_m[0]} m) leave nothing of a {width} px wide image to match")
    return min_d, num_d


def to_ir8(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear grey -> 8 bit with one exposure for both views (one sensor clock, one gain), metered on
    the left view."""
    level = float(np.percentile(left, EXPOSURE_PERCENTILE))
    scale = IR_WHITE / level if level > 0 else 0.0

    def quantise(image):
        return np.clip(np.rint(image.astype(np.float64) * scale), 0, 255).astype(np.uint8)
    return quantise(left), quantise(right)


def stereo_depth(left: np.ndarray, right: np.ndarray, K: np.ndarray, baseline_m: float, cfg) -> np.ndarray:
    """(H, W) float32 depth in metres along the optical axis of the left camera, 0 = no return.

    ``left``/``right``: (H, W) linear grey images of a rectified pair, right camera ``baseline_m``
    along the left one's +x axis. ``cfg``: ``DepthSensorConfig`` (range_m, stereo_block_size,
    stereo_uniqueness).
    """
    left, right = np.asarray(left), np.asarray(right)
    if left.ndim != 2 or left.shape != right.shape:
        raise ConfigError(f"stereo pair must be two (H, W) images of one size, got {left.shape} and {right.shape}")
    height, width = left.shape
    fx = float(K[0][0])
    min_d, num_d = checked_disparity_range(fx, baseline_m, cfg.range_m, width)
    block = cfg.stereo_block_size
    matcher = cv2.StereoSGBM_create(
        minDisparity=min_d, numDisparities=num_d, blockSize=block,
        P1=8 * block * block, P2=32 * block * block,  # smoothness penalties as OpenCV suggests for one channel
        disp12MaxDiff=LR_MAX_DIFF_PX, preFilterCap=PRE_FILTER_CAP, uniquenessRatio=cfg.stereo_uniqueness,
        speckleWindowSize=max(4, round(SPECKLE_WINDOW_PX_AT_VGA * height * width / (640 * 480))),
        speckleRange=SPECKLE_RANGE_PX, mode=cv2.STEREO_SGBM_MODE_SGBM)
    ir_left, ir_right = to_ir8(left, right)
    disparity = matcher.compute(ir_left, ir_right).astype(np.float32) / cv2.StereoMatcher_DISP_SCALE
    valid = disparity >= max(min_d, 1)  # the matcher marks failures with minDisparity - 1
    valid[:, :min_d + num_d] = False  # these left columns have no partner over the whole search range
    depth = np.zeros((height, width), np.float32)
    depth[valid] = fx * baseline_m / disparity[valid]
    depth[(depth < cfg.range_m[0]) | (depth > cfg.range_m[1])] = 0.0
    return depth
