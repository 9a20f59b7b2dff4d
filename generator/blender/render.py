"""Cycles settings, camera placement and reading one view's passes back as arrays."""

from __future__ import annotations

import os
import time

import bpy
import cv2
import numpy as np
from mathutils import Matrix

from generator import exposure
from generator.blender import compat, devices
from generator.blender.scene import CAMERA_LIGHT
from generator.geometry.camera import T_CV_FROM_BLENDER, Intrinsics, blender_camera_params
from generator.config import CameraConfig, RenderConfig
from generator.sensors.rgb import RgbSensorConfig
from generator.geometry.lens import Lens
from generator.recipe import BinParams, View
from generator.backend import PinholeView, RenderedView, SceneError
from generator.render_device import RenderDevice
from generator.sensors import rgb as rgb_sensor_model

_GUIDES = {"none": "RGB", "albedo": "RGB_ALBEDO", "albedo_normal": "RGB_ALBEDO_NORMAL"}
BACKGROUND_DEPTH = 1e9  # Cycles writes ~1e10 where a ray hits nothing
VIEW_TRANSFORMS = {"standard": "Standard", "agx": "AgX"}  # camera.view_transform -> Blender's name


def configure_cycles(scene, cfg: RenderConfig, seed: int) -> RenderDevice:
    """Set Cycles up for ``cfg``; returns the device it renders on."""
    scene.render.engine = "CYCLES"
    cycles = scene.cycles
    device = devices.select(cfg.device)
    devices.apply(scene, device)
    cycles.samples = cfg.samples
    cycles.use_adaptive_sampling = cfg.adaptive_threshold > 0
    if cfg.adaptive_threshold > 0:
        cycles.adaptive_threshold = cfg.adaptive_threshold
    cycles.use_denoising = cfg.denoiser != "none"
    if cfg.denoiser != "none":
        cycles.denoiser = "OPENIMAGEDENOISE"
        cycles.denoising_input_passes = _GUIDES[cfg.denoise_guides]
        cycles.denoising_prefilter = cfg.denoise_prefilter.upper()
        cycles.denoising_quality = cfg.denoise_quality.upper()
    cycles.max_bounces = cfg.max_bounces
    cycles.sample_clamp_indirect = cfg.clamp_indirect
    cycles.caustics_reflective = cfg.caustics
    cycles.caustics_refractive = cfg.caustics
    cycles.use_light_tree = cfg.light_tree
    cycles.use_auto_tile = True
    cycles.tile_size = cfg.tile_size
    cycles.seed = seed
    scene.render.threads_mode = "FIXED" if cfg.threads else "AUTO"
    if cfg.threads:
        scene.render.threads = cfg.threads
    scene.render.use_persistent_data = True
    scene.render.film_transparent = False
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    scene.render.dither_intensity = 0.0  # 8-bit output from Blender (AgX) is quantised like ours: no noise
    layer = scene.view_layers[0]
    layer.use_pass_z = True
    layer.use_pass_object_index = True
    compat.set_multilayer_exr_output(scene.render.image_settings)
    return device


RENDER_CAMERA = "binsynth_render_camera"


def create_camera(scene, intr: Intrinsics, cam_cfg: CameraConfig, name: str = RENDER_CAMERA):
    obj = bpy.data.objects.new(name, bpy.data.cameras.new(name))
    scene.collection.objects.link(obj)
    set_intrinsics(scene, obj, intr, cam_cfg)
    return obj


def set_intrinsics(scene, camera_obj, intr: Intrinsics, cam_cfg: CameraConfig) -> None:
    """Make ``camera_obj`` the scene's camera with the config's K, resolution and clipping."""
    params = blender_camera_params(intr)
    data = camera_obj.data
    data.sensor_fit = "HORIZONTAL"
    data.sensor_width = params.sensor_width_mm
    data.lens = params.lens_mm
    data.shift_x = params.shift_x
    data.shift_y = params.shift_y
    data.clip_start = cam_cfg.clip_start_m
    data.clip_end = cam_cfg.clip_end_m
    scene.camera = camera_obj
    scene.render.resolution_x = intr.width
    scene.render.resolution_y = intr.height
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = params.pixel_aspect_x
    scene.render.pixel_aspect_y = params.pixel_aspect_y


def place_camera(camera_obj, view: View) -> None:
    camera_obj.matrix_world = Matrix((view.T_world_from_cam @ T_CV_FROM_BLENDER).tolist())


def _move_camera_light(scene, view: View) -> None:
    """A camera-mounted light (ring light) goes where the camera goes, at its offset in the camera's frame."""
    light = scene.objects.get(CAMERA_LIGHT)
    if light is not None:
        offset = np.eye(4)
        offset[:3, 3] = tuple(light["offset_m"])
        light.matrix_world = Matrix((view.T_world_from_cam @ T_CV_FROM_BLENDER @ offset).tolist())


def read_passes(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        with compat.silenced_output():  # OpenEXR prints its own complaints about a damaged file
            combined, depth, index = compat.read_exr_passes(path)
    except Exception as exc:  # Blender reports a failed write only in its log: a missing or cut-off file
        raise SceneError(f"{path}: Blender could not write the rendered view ({type(exc).__name__}); "
                         "is the disk full?") from None
    depth = np.where(depth >= BACKGROUND_DEPTH, 0.0, depth).astype(np.float32)
    return combined[..., :3].astype(np.float32), depth, np.rint(index).astype(np.uint16)


def render_view(scene, camera_obj, view: View, scratch_dir: str, cam_cfg: CameraConfig, bin_params: BinParams,
                lens: Lens | None = None, rgb_sensor: RgbSensorConfig | None = None,
                noise_rng: np.random.Generator | None = None) -> RenderedView:
    """Render one view; its colour is exposed (fixed or metered on the bin interior), passed through the
    colour sensor (``rgb_sensor``: noise, vignetting, white balance, drawn from ``noise_rng``) and turned
    into 8-bit sRGB by the configured view transform. Depth and instance map depend on none of these.
    With a ``lens`` the camera must hold ``lens.ideal`` (set_intrinsics): the pinhole render is remapped
    into the distorted image, and kept in the record for the depth sensors."""
    place_camera(camera_obj, view)
    _move_camera_light(scene, view)
    path = os.path.join(scratch_dir, f"view_{view.view_id:03d}.exr")
    start = time.perf_counter()
    with compat.silenced_output():
        compat.render_to_multilayer_exr(scene, path)  # fx != fy needs a detour on Blender 5.0
    combined, depth, instance_map = read_passes(path)
    os.remove(path)
    rendered_K = lens.ideal.K if lens else view.intrinsics.K
    ev = exposure.exposure_ev(cam_cfg.exposure, combined, exposure.bin_interior_points(bin_params),
                              rendered_K, view.T_cam_from_world)
    if cam_cfg.view_transform == "standard":
        light = combined * np.float32(2.0 ** ev)
        if lens:
            light = lens.remap_colour(light)
        if rgb_sensor is not None and not rgb_sensor.ideal:
            light = rgb_sensor_model.sensor_image(light, view.intrinsics.K, rgb_sensor, noise_rng)
        rgb = exposure.linear_to_srgb8(light)
    else:  # the config refuses a colour sensor model with a view transform other than standard
        rgb = _blender_view_transform(scene, ev, VIEW_TRANSFORMS[cam_cfg.view_transform], scratch_dir)
        if lens:
            rgb = lens.remap_colour(rgb)
    pinhole = None
    if lens:
        pinhole = PinholeView(rendered_K, depth, instance_map)
        depth, instance_map = lens.remap_labels(depth), lens.remap_labels(instance_map)
    seconds = time.perf_counter() - start
    return RenderedView(view.view_id, rgb, depth, instance_map, seconds, exposure_ev=ev, pinhole=pinhole)


def _blender_view_transform(scene, ev: float, view_transform: str, scratch_dir: str) -> np.ndarray:
    """The render result through Blender's own view transform at exposure ``ev``, as 8-bit sRGB.

    AgX is an OpenColorIO chain (gamut inset, log2 allocation, a 3D LUT, display encoding); having
    Blender apply it keeps the result exactly what Blender shows rather than a re-implementation.
    """
    settings = scene.view_settings
    settings.view_transform, settings.exposure = view_transform, ev
    path = os.path.join(scratch_dir, "view_transformed.png")
    try:
        with compat.silenced_output():
            compat.save_render_result_png(scene, path)
        bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    finally:
        settings.view_transform, settings.exposure = "Standard", 0.0
        if os.path.exists(path):
            os.remove(path)
    return np.ascontiguousarray(bgr[..., ::-1])
