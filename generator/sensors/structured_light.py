"""What a structured-light depth camera would measure, from the ground-truth depth and the scene's
meshes (pure numpy; config: ``sensor.depth``, docs/labels.md "Sensor depth").

A projector sits beside the camera (PrimeSense class: Kinect v1, Xtion). Pixels whose surface the
projector cannot light are holes, found with a shadow map of the scene's meshes seen from the
projector. The noise model is that of Nguyen, Izadi and Lovell, "Modeling Kinect Sensor Noise for
Improved 3D Reconstruction and Tracking" (3DIMPVT 2012), with theta the angle between the surface
normal and the camera ray:

    lateral  sigma_L(theta)    = a + b * theta / (pi/2 - theta)                                pixels
    axial    sigma_z(z, theta) = a + b * (z - z0)^2 + c / sqrt(z) * theta^2 / (pi/2 - theta)^2 metres

The measured disparity fx * baseline / z is quantised (Kinect v1: 1/8 pixel). Transparent and
metal objects change what comes back (``material_effects``, configured by ``MaterialResponse``).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Annotated

import numpy as np
from pydantic import Field, model_validator
from scipy.special import ndtr

from generator.errors import ConfigError
from generator.geometry.camera import backproject, project_camera
from generator.geometry.raster import cull_back_faces, rasterize_depth, to_camera
from generator.schema import Section
from generator.sensors.measurement import SensorView

# Both angle terms diverge at grazing incidence (theta -> pi/2), where the model was not measured
# (Nguyen et al. fit it up to about 70 degrees); the angle is clipped here.
THETA_MAX = np.radians(85.0)
# Lateral noise moves depth edges only: a jittered sample replaces a pixel's depth when the two
# differ by more than this many pixel footprints (z / fx) per pixel of offset, i.e. more than a
# surface at ~80 degrees to the ray changes; smooth surfaces keep their own depth.
EDGE_SLOPE = 6.0
# A point is in the projector's shadow when the shadow map holds a surface nearer than the point
# by more than this many pixel footprints (z / fx); nearer than that it is the point's own surface.
SHADOW_TOLERANCE_PX = 2.0


class StructuredLightConfig(Section):
    """Defaults after PrimeSense-class sensors (Kinect v1, Xtion): 75 mm baseline, 1/8-pixel disparity
    steps; noise model of Nguyen, Izadi and Lovell (3DIMPVT 2012)."""

    projector_baseline_m: float = Field(0.075, gt=0, le=1, description="projector offset from the camera along its "
                                                                       "+x axis (image right)")
    axial_noise: tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)], float] = Field(
        (0.0012, 0.0019, 0.4), description="(a, b, z0): axial noise sigma(z) = a + b (z - z0)^2 metres at depth z")
    axial_noise_angle: float = Field(0.0001, ge=0, description="c of the angle term c / sqrt(z) * theta^2 / "
                                                               "(pi/2 - theta)^2 added to sigma(z); 0 = off")
    lateral_noise_px: tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]] = Field(
        (0.8, 0.035), description="(a, b): lateral noise sigma = a + b * theta / (pi/2 - theta) pixels, which "
                                  "moves depth edges")
    disparity_step_px: float = Field(0.125, ge=0, le=1, description="disparity quantisation step; 0 = off")


class MaterialResponse(Section):
    """What clear and metal objects return (``material_effects``). A section of its own, after every
    model's fields, as saved configs have always held them; the stereo model's infrared renders refract
    and mirror the dots themselves, so only this model reads it."""

    transparent_behind_share: float = Field(
        0.5, ge=0, le=1, description="share of a transparent object's pixels that return the depth of what lies "
                                     "behind it; the others return nothing")
    metal_hole_share: float = Field(0.3, ge=0, le=1, description="share of a metal object's pixels that return nothing")
    metal_outlier_share: float = Field(0.05, ge=0, le=1, description="share of a metal object's pixels that return an "
                                                                     "outlier (a depth off by up to outlier_m)")
    outlier_m: float = Field(0.05, gt=0, le=1, description="largest depth error of an outlier")
    blob_px: int = Field(6, ge=1, le=256, description="material holes and outliers come in blobs about this wide")

    @model_validator(mode="after")
    def _shares(self):
        if self.metal_hole_share + self.metal_outlier_share > 1:
            raise ValueError("metal_hole_share plus metal_outlier_share must not exceed 1")
        return self


def measure(view: SensorView, cfg) -> np.ndarray:
    """The table's measure function (``generator.sensors.DEPTH_SENSORS``)."""
    return structured_light_depth(view.depth, view.instance_map, view.K, view.T_cam_from_world, view.meshes,
                                  view.bin_mesh, view.transparent_ids, view.metal_ids, cfg, view.rng)


def structured_light_depth(depth: np.ndarray, instance_map: np.ndarray, K: np.ndarray,
                           T_cam_from_world: np.ndarray, meshes: dict[int, object], bin_mesh,
                           transparent_ids: Iterable[int], metal_ids: Iterable[int], cfg,
                           rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 depth in metres a structured-light sensor returns (0 = no return).

    ``depth`` is the ground-truth planar depth (0 = no hit), ``instance_map`` the instance ids (0 =
    no object), ``meshes`` the world-frame meshes keyed by instance_id, ``bin_mesh`` the bin (both
    cast projector shadows; transparent objects do not, the pattern passes through them), ``cfg`` a
    ``DepthSensorConfig`` (its range, ``StructuredLightConfig`` and ``MaterialResponse`` fields). Steps, in this order:

    1. materials (``material_effects``): what surface the pattern comes back from, so that the
       depths behind clear objects and the metal outliers are measured like any return below;
    2. projector shadows (a shadow map from a pinhole ``projector_baseline_m`` along camera +x);
    3. lateral noise sigma_L(theta) (Nguyen et al. 2012): each pixel reads the return of a jittered
       position, which only changes pixels near depth edges;
    4. axial noise sigma_z(z, theta) (Nguyen et al. 2012) on the depth it now holds;
    5. disparity fx * baseline / z rounded to ``disparity_step_px``: the sensor reports a
       quantised disparity of its noisy match, so quantisation comes after the noise;
    6. ``range_m``: the sensor drops reported depths outside its working range.
    """
    depth = _check_depth(depth, instance_map)
    K = np.asarray(K, float)
    transparent_ids, metal_ids = _ids(transparent_ids), _ids(metal_ids)  # iterables read more than once
    transparent = _id_mask(instance_map, transparent_ids)
    height, width = depth.shape
    behind = (depth_behind(K, T_cam_from_world, width, height, meshes, transparent_ids, bin_mesh)
              if transparent.any() else np.zeros_like(depth))
    seen = np.where(transparent, behind, depth)  # the true surfaces the pattern falls on
    surface = material_effects(depth, behind, instance_map, transparent_ids, metal_ids, cfg, rng)
    clear = set(transparent_ids)
    casters = [mesh for instance_id, mesh in meshes.items() if instance_id not in clear]
    lit = _projector_lit(seen, K, T_cam_from_world, casters, bin_mesh, cfg.projector_baseline_m)
    surface = np.where(lit, surface, 0.0)
    theta = _incidence_angle(seen, K)
    surface, theta = _lateral_noise(surface, theta, K[0, 0], cfg.lateral_noise_px, rng)
    measured = _axial_noise(surface, theta, cfg.axial_noise, cfg.axial_noise_angle, rng)
    measured = _quantise_disparity(measured, K[0, 0] * cfg.projector_baseline_m, cfg.disparity_step_px)
    near, far = cfg.range_m
    return np.where((measured >= near) & (measured <= far), measured, 0.0).astype(np.float32)


def material_effects(sensor_depth: np.ndarray, depth_behind: np.ndarray, instance_map: np.ndarray,
                     transparent_ids: Iterable[int], metal_ids: Iterable[int], cfg,
                     rng: np.random.Generator) -> np.ndarray:
    """Clear and metal objects' returns, as float32 metres (0 = no return).

    On transparent objects' pixels a share ``transparent_behind_share`` returns ``depth_behind`` (what
    lies behind the object, 0 where nothing), the others nothing. On metal objects' pixels a share
    ``metal_hole_share`` returns nothing and a share ``metal_outlier_share`` a depth off by up to
    ``outlier_m``. Each choice comes from a smooth random field about ``blob_px`` wide whose value at
    every pixel is uniform on [0, 1), so holes and outliers come in patches, as on real sensors, at
    exactly the configured shares in expectation.
    """
    sensor_depth = _check_depth(sensor_depth, instance_map)
    depth_behind = _check_depth(depth_behind, instance_map)
    transparent, metal = _id_mask(instance_map, transparent_ids), _id_mask(instance_map, metal_ids)
    if (transparent & metal).any():
        raise ConfigError("an object cannot be both transparent and metal")
    height, width = sensor_depth.shape
    # Three fields drawn whatever the scene holds, so the stream of draws does not depend on it.
    through, shine, error = (_blob_field(height, width, cfg.blob_px, rng) for _ in range(3))
    out = sensor_depth.astype(np.float32)
    out[transparent] = np.where(through < cfg.transparent_behind_share, depth_behind, 0.0)[transparent]
    hole = metal & (shine < cfg.metal_hole_share)
    outlier = metal & ~hole & (shine < cfg.metal_hole_share + cfg.metal_outlier_share) & (out > 0)
    out[outlier] += ((2.0 * error - 1.0) * cfg.outlier_m)[outlier]
    out[hole | (out < 0)] = 0.0
    return out


def depth_behind(K: np.ndarray, T_cam_from_world: np.ndarray, width: int, height: int,
                 meshes: dict[int, object], exclude_ids: Iterable[int], bin_mesh) -> np.ndarray:
    """(H, W) float32 planar depth the camera would see with the objects ``exclude_ids`` removed
    (the other world-frame ``meshes`` and the bin), 0 where nothing is behind."""
    excluded = set(_ids(exclude_ids))
    kept = [mesh for instance_id, mesh in meshes.items() if instance_id not in excluded]
    near = _scene_depth(np.asarray(T_cam_from_world, float), kept, bin_mesh, np.asarray(K, float), width, height)
    return np.where(np.isfinite(near), near, 0.0).astype(np.float32)


def _projector_lit(depth: np.ndarray, K: np.ndarray, T_cam_from_world: np.ndarray, casters: list,
                  bin_mesh, baseline_m: float) -> np.ndarray:
    """(H, W) bool: False where the surface at ``depth`` (0 = none) lies in the projector's shadow.

    The projector is a pinhole ``baseline_m`` along the camera's +x axis with the camera's
    orientation and K. The world-frame ``casters`` and the bin are rasterised from it onto a canvas
    widened to the left (it sees each point a disparity fx * baseline / z left of where the camera
    does); a point is shadowed when all four shadow-map samples around its projection hold a surface
    nearer than it (a plane lies between its four samples, so surfaces do not shadow themselves).
    """
    K = np.asarray(K, float)
    lit = np.ones(depth.shape, bool)
    valid = depth > 0
    if not valid.any():
        return lit
    height, width = depth.shape
    offset = np.array([baseline_m, 0.0, 0.0])
    points = backproject(np.where(valid, depth, 0.0).astype(float), K, np.eye(4))[valid] - offset
    u, v = project_camera(K, points).T
    left = max(int(np.floor(u.min())) - 1, -3 * width)  # points further left than that count as lit
    K_proj = K.copy()
    K_proj[0, 2] -= left
    canvas_width = width - left + 1
    T_proj_from_world = np.array(T_cam_from_world, float)
    T_proj_from_world[:3, 3] -= offset
    shadow_map = _scene_depth(T_proj_from_world, casters, bin_mesh, K_proj, canvas_width, height)
    # Sample the four pixel centres around each projection (centre of pixel (i, j) at (j + .5, i + .5)).
    col, row = u - left - 0.5, v - 0.5
    j0, i0 = np.floor(col).astype(int), np.floor(row).astype(int)
    inside = (j0 >= 0) & (j0 + 1 < canvas_width)
    j0 = np.clip(j0, 0, canvas_width - 2)
    i0 = np.clip(i0, 0, height - 2) if height > 1 else np.zeros_like(i0)
    i1 = np.minimum(i0 + 1, height - 1)
    farthest = np.maximum.reduce([shadow_map[i0, j0], shadow_map[i0, j0 + 1],
                                  shadow_map[i1, j0], shadow_map[i1, j0 + 1]])
    z = points[:, 2]
    shadowed = inside & (farthest < z - SHADOW_TOLERANCE_PX * z / K[0, 0])
    lit[valid] = ~shadowed
    return lit


def _incidence_angle(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) angle in radians between the surface normal and the camera ray, from the depth map
    (0 where there is no depth), clipped to THETA_MAX.

    Tangents are one-sided differences towards the neighbour of nearer depth, so a pixel beside a
    depth edge takes the normal of its own surface; with no valid neighbour along an axis the
    surface is taken as parallel to the image there.
    """
    valid = depth > 0
    points = backproject(np.where(valid, depth, 0.0).astype(float), np.asarray(K, float), np.eye(4))
    t_u = _tangent(points, valid, axis=1, fallback=(1.0, 0.0, 0.0))
    t_v = _tangent(points, valid, axis=0, fallback=(0.0, 1.0, 0.0))
    normal = np.cross(t_u, t_v)
    norms = np.linalg.norm(normal, axis=-1) * np.linalg.norm(points, axis=-1)
    cosine = np.abs(np.einsum("ijk,ijk->ij", normal, points)) / np.where(norms > 0, norms, 1.0)
    theta = np.arccos(np.clip(cosine, 0.0, 1.0))
    return np.where(valid & (norms > 0), np.minimum(theta, THETA_MAX), 0.0)


def _tangent(points: np.ndarray, valid: np.ndarray, axis: int, fallback: tuple[float, float, float]) -> np.ndarray:
    n = points.shape[axis]
    head = tuple(slice(1, n) if k == axis else slice(None) for k in range(2))
    tail = tuple(slice(0, n - 1) if k == axis else slice(None) for k in range(2))
    step = points[head] - points[tail]  # between each pixel and its next along the axis
    ok = valid[head] & valid[tail]
    forward, backward = np.zeros_like(points), np.zeros_like(points)
    ok_forward, ok_backward = np.zeros_like(valid), np.zeros_like(valid)
    forward[tail], ok_forward[tail] = step, ok
    backward[head], ok_backward[head] = step, ok
    use_forward = ok_forward & (~ok_backward | (np.abs(forward[..., 2]) <= np.abs(backward[..., 2])))
    return np.where(use_forward[..., None], forward,
                    np.where(ok_backward[..., None], backward, np.asarray(fallback)))


def _lateral_noise(surface: np.ndarray, theta: np.ndarray, fx: float, coefficients: tuple[float, float],
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Each pixel reads the return at its position jittered by sigma_L(theta) pixels (nearest pixel,
    no blending: a real sensor reports one surface, not a flying pixel between two); the jittered
    return is taken only across a depth edge or a hole's border."""
    a, b = coefficients
    height, width = surface.shape
    jitter = rng.standard_normal((2, height, width)) * (a + b * theta / (np.pi / 2 - theta))
    rows, cols = np.indices((height, width))
    src_row = np.clip(np.rint(rows + jitter[0]).astype(int), 0, height - 1)
    src_col = np.clip(np.rint(cols + jitter[1]).astype(int), 0, width - 1)
    source = surface[src_row, src_col]
    reach = np.maximum(1.0, np.hypot(src_row - rows, src_col - cols))
    jump = np.abs(source - surface) > EDGE_SLOPE * reach * np.maximum(source, surface) / fx
    take = ((source > 0) != (surface > 0)) | ((source > 0) & (surface > 0) & jump)
    return np.where(take, source, surface), np.where(take, theta[src_row, src_col], theta)


def _axial_noise(surface: np.ndarray, theta: np.ndarray, coefficients: tuple[float, float, float],
                 angle_coefficient: float, rng: np.random.Generator) -> np.ndarray:
    a, b, z0 = coefficients
    noise = rng.standard_normal(surface.shape)
    valid = surface > 0
    z = np.where(valid, surface, 1.0).astype(float)
    sigma = a + b * (z - z0) ** 2 + angle_coefficient / np.sqrt(z) * theta ** 2 / (np.pi / 2 - theta) ** 2
    measured = z + sigma * noise
    return np.where(valid & (measured > 0), measured, 0.0)


def _quantise_disparity(depth: np.ndarray, fx_baseline: float, step_px: float) -> np.ndarray:
    if step_px == 0:
        return depth
    valid = depth > 0
    disparity = np.rint(fx_baseline / np.where(valid, depth, 1.0) / step_px) * step_px
    return np.where(valid & (disparity > 0), fx_baseline / np.where(disparity > 0, disparity, 1.0), 0.0)


def _blob_field(height: int, width: int, blob_px: int, rng: np.random.Generator) -> np.ndarray:
    """(H, W) field, uniform on [0, 1) at every pixel, smooth over about ``blob_px`` pixels: white
    Gaussian noise on a grid of that spacing (randomly shifted), interpolated bilinearly, divided by
    the interpolation's own standard deviation at each pixel and mapped through the normal CDF."""
    grid = rng.standard_normal((int(np.ceil(height / blob_px)) + 2, int(np.ceil(width / blob_px)) + 2))
    shift = rng.random(2)
    y = (np.arange(height) + 0.5) / blob_px + shift[0]
    x = (np.arange(width) + 0.5) / blob_px + shift[1]
    i0, j0 = np.floor(y).astype(int), np.floor(x).astype(int)
    wy, wx = (y - i0)[:, None], (x - j0)[None, :]
    value = ((1 - wy) * ((1 - wx) * grid[np.ix_(i0, j0)] + wx * grid[np.ix_(i0, j0 + 1)])
             + wy * ((1 - wx) * grid[np.ix_(i0 + 1, j0)] + wx * grid[np.ix_(i0 + 1, j0 + 1)]))
    std = np.sqrt(((1 - wy) ** 2 + wy ** 2) * ((1 - wx) ** 2 + wx ** 2))
    return ndtr(value / std)


def _scene_depth(T_frame_from_world: np.ndarray, meshes: list, bin_mesh, K: np.ndarray, width: int,
                 height: int) -> np.ndarray:
    """Nearest planar depth seen by a pinhole (K, pose) of the world-frame objects (closed: back faces
    culled; a deformable's sheet two-sided) and the bin (two-sided: an authored bin may be open or
    single-sided); inf where none."""
    closed = [mesh for mesh in meshes if cull_back_faces(mesh)]
    two_sided = [mesh for mesh in meshes if not cull_back_faces(mesh)] + ([bin_mesh] if bin_mesh is not None else [])
    return np.minimum(_nearest_depth(T_frame_from_world, closed, K, width, height, cull_back_faces=True),
                      _nearest_depth(T_frame_from_world, two_sided, K, width, height, cull_back_faces=False))


def _nearest_depth(T_frame_from_world: np.ndarray, meshes: list, K: np.ndarray, width: int, height: int,
                   cull_back_faces: bool) -> np.ndarray:
    """Nearest planar depth of ``meshes`` (world frame), inf where none: one call for all of them, as
    the rasteriser batches triangles across meshes."""
    if not meshes:
        return np.full((height, width), np.inf)
    starts = np.cumsum([0] + [len(mesh.vertices) for mesh in meshes[:-1]])
    vertices = np.concatenate([np.asarray(mesh.vertices, float) for mesh in meshes])
    faces = np.concatenate([np.asarray(mesh.faces) + start for mesh, start in zip(meshes, starts)])
    return rasterize_depth(to_camera(vertices, T_frame_from_world), faces, K, width, height,
                           cull_back_faces=cull_back_faces)


def _check_depth(depth: np.ndarray, instance_map: np.ndarray) -> np.ndarray:
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.shape != np.shape(instance_map):
        raise ConfigError(f"depth of shape {depth.shape} does not match the instance map's {np.shape(instance_map)}")
    return depth


def _ids(ids: Iterable[int]) -> list[int]:
    return [int(i) for i in ids]


def _id_mask(instance_map: np.ndarray, ids: Iterable[int]) -> np.ndarray:
    return np.isin(instance_map, _ids(ids))
