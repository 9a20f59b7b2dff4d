"""Camera-like exposure (pure numpy): meter a view's linear render on the bin interior, as an
industrial camera's auto-exposure meters its region of interest, and scale it before the view
transform. Only colour is affected; depth and the instance map come from the same render untouched.

Auto exposure takes the smaller of two EVs: one that brings the mean luminance of the region to
mid-grey, and one that keeps a high percentile of the brightest channel below clipping, so that a
bin of white or glossy parts keeps its highlights instead of blowing out (what a machine-vision AE
with highlight priority does). EVs are rounded to 1/100 stop, so the recorded value is the applied one.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

MID_GREY = 0.18  # linear luminance the region's mean is metered to
HIGHLIGHT_PERCENTILE = 99.7  # of the brightest channel over the region ...
HIGHLIGHT_LEVEL = 0.92  # ... is kept at this linear level (sRGB 247 of 255)
EV_LIMITS = (-16.0, 16.0)
MIN_REGION_PIXELS = 64  # a smaller metering region (bin out of view) meters the whole image
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])  # Rec.709 / linear sRGB primaries


def bin_interior_points(bin_params) -> np.ndarray:
    """(8, 3) world corners of the bin's inside: the rim opening and the inner floor."""
    cx, cy = bin_params.centre_xy()
    points = []
    for (hx, hy), z in ((bin_params.inner_rim_half_extents(), bin_params.rim_z()),
                        (bin_params.inner_floor_half_extents(), bin_params.floor_z())):
        points += [(cx + sx * hx, cy + sy * hy, z) for sx in (-1, 1) for sy in (-1, 1)]
    return np.asarray(points, float)


def metering_mask(points_world: np.ndarray, K: np.ndarray, T_cam_from_world: np.ndarray,
                  width: int, height: int) -> np.ndarray:
    """(H, W) bool: the convex hull of the points' projection (all of the image if any lies behind)."""
    cam = points_world @ T_cam_from_world[:3, :3].T + T_cam_from_world[:3, 3]
    if (cam[:, 2] <= 1e-6).any():
        return np.ones((height, width), bool)
    uv = cam[:, :2] / cam[:, 2:3] @ K[:2, :2].T + K[:2, 2]
    # Pixel centres are at integer + 0.5 in K's convention, at integers in OpenCV's raster.
    hull = cv2.convexHull(np.round((uv - 0.5) * 16).astype(np.int32))
    mask = np.zeros((height, width), np.uint8)
    cv2.fillConvexPoly(mask, hull, 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def auto_exposure_ev(linear: np.ndarray, region: np.ndarray) -> float:
    """The EV (a factor 2**EV on the linear colour) that auto exposure applies to this view."""
    pixels = linear[region] if int(region.sum()) >= MIN_REGION_PIXELS else linear.reshape(-1, 3)
    pixels = np.asarray(pixels, np.float64)
    mean_luminance = float((pixels @ LUMINANCE).mean())
    highlight = float(np.percentile(pixels.max(axis=1), HIGHLIGHT_PERCENTILE))
    candidates = [EV_LIMITS[1]]
    if mean_luminance > 0:
        candidates.append(math.log2(MID_GREY / mean_luminance))
    if highlight > 0:
        candidates.append(math.log2(HIGHLIGHT_LEVEL / highlight))
    return round(min(max(min(candidates), EV_LIMITS[0]), EV_LIMITS[1]), 2)


def exposure_ev(setting, linear: np.ndarray, region_points: np.ndarray, K: np.ndarray,
                T_cam_from_world: np.ndarray) -> float:
    """``setting`` is ``camera.exposure``: "auto" meters the view, a number is a fixed EV."""
    if setting != "auto":
        return float(setting)
    height, width = linear.shape[:2]
    return auto_exposure_ev(linear, metering_mask(region_points, K, T_cam_from_world, width, height))


def linear_to_srgb8(linear: np.ndarray) -> np.ndarray:
    """Blender's 'Standard' view transform: the sRGB transfer function, then 8-bit quantisation."""
    c = np.clip(linear, 0.0, 1.0)
    srgb = np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)
    return np.round(srgb * 255.0).astype(np.uint8)
