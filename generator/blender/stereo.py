"""The infrared pair of an active-stereo depth camera (D415-class): two grey Cycles renders of one view.

The left view is the colour camera itself, so the matched depth is registered to the colour image;
the right view is ``stereo_baseline_m`` along the camera's +x axis with the same orientation and K
(a rectified pair). A dot projector at the left camera lights the scene with a seeded random-dot
pattern; the scene's own lights, dimmed, are the ambient infrared. Everything touched is restored, so
the colour renders before and after are unchanged.
"""

from __future__ import annotations

import math
import os

import bpy
import numpy as np
from mathutils import Matrix

from generator.blender import compat, render
from generator.geometry.camera import T_CV_FROM_BLENDER
from generator.recipe import View

PROJECTOR = "binsynth_ir_projector"
PROJECTOR_POWER_W = 150.0  # a spot light's watts; at ~1 m its dots outshine the dimmed room light
AMBIENT_IR = 0.2  # the scene's lights and world in the infrared band, relative to their visible power
DOT_PITCH_PX = 3.0  # one dot per cell of this many pixels of the left (projector) camera, at a random spot in it
DOT_RADIUS_PX = 1.0  # dots cover about pi 1^2 / 3^2 = 35 % of the image (smaller ones are noisy at few samples)
DOT_EDGE_PX = 1.0  # a dot's edge ramps over this width (the projector's optics are not perfectly sharp)
LUMINANCE = np.array([0.2126, 0.7152, 0.0722], np.float32)  # Rec. 709, Blender's linear primaries


def _math(nodes, links, operation: str, a, b, c=None):
    """A Math node of ``operation`` on sockets or numbers; returns its output socket."""
    node = nodes.new("ShaderNodeMath")
    node.operation = operation
    for socket, value in zip(node.inputs, (a, b, c)):
        if value is None:
            continue
        if isinstance(value, (int, float)):
            socket.default_value = value
        else:
            links.new(value, socket)
    return node.outputs[0]


def _add_projector(scene, camera_obj, seed: int):
    """A point-like spot light at the camera projecting a seeded random-dot pattern over the image.

    The Normal texture coordinate of a Cycles spot light is the emission direction in the light's
    own frame (it looks along -Z, like a camera); dividing by -z gives the projective coordinates.
    The dots are the feature points of a 2D Voronoi texture over those coordinates (one per cell),
    the seed shifting the texture by whole cells: procedural, so no image datablock (whose pixels
    Cycles' persistent data could keep from an earlier pair) is involved. The field comes from the
    camera itself, which may hold a wider pinhole than the view's K (the ideal image that lens
    distortion is remapped from).
    """
    corners = np.array([tuple(c) for c in camera_obj.data.view_frame(scene=scene)])
    tan = corners[:, :2] / -corners[:, 2:]  # image-plane corners at unit distance
    half = float(np.abs(tan).max())
    pixel = (tan[:, 0].max() - tan[:, 0].min()) / scene.render.resolution_x  # one pixel's width at unit distance

    light = bpy.data.lights.new(PROJECTOR, type="SPOT")
    light.energy = PROJECTOR_POWER_W
    light.shadow_soft_size = 0.0  # a point source: sharp dots
    light.spot_size = min(math.pi, 2.1 * math.atan(half * math.sqrt(2)))  # the image's corners, and a margin
    light.spot_blend = 0.0
    light.use_nodes = True
    nodes, links = light.node_tree.nodes, light.node_tree.links
    split = nodes.new("ShaderNodeSeparateXYZ")
    links.new(nodes.new("ShaderNodeTexCoord").outputs["Normal"], split.inputs["Vector"])
    forward = _math(nodes, links, "MULTIPLY", split.outputs["Z"], -1.0)
    join = nodes.new("ShaderNodeCombineXYZ")
    # whole cells, few enough that float32 keeps the position within a cell to 1e-3
    shift = np.random.default_rng(seed).integers(0, 4096, 2)
    for axis, cells in zip("XY", shift):
        ratio = _math(nodes, links, "DIVIDE", split.outputs[axis], forward)
        links.new(_math(nodes, links, "MULTIPLY_ADD", ratio, 1.0 / (pixel * DOT_PITCH_PX), float(cells)),
                  join.inputs[axis])
    dots = nodes.new("ShaderNodeTexVoronoi")
    dots.voronoi_dimensions, dots.feature, dots.distance = "2D", "F1", "EUCLIDEAN"
    links.new(join.outputs["Vector"], dots.inputs["Vector"])
    dots.inputs["Scale"].default_value = 1.0  # the coordinates are in cells already
    dots.inputs["Randomness"].default_value = 1.0
    ramp = nodes.new("ShaderNodeMapRange")  # distance to the nearest dot (in cells) -> brightness
    ramp.interpolation_type, ramp.clamp = "SMOOTHSTEP", True
    links.new(dots.outputs["Distance"], ramp.inputs["Value"])
    ramp.inputs["From Min"].default_value = (DOT_RADIUS_PX + DOT_EDGE_PX / 2) / DOT_PITCH_PX
    ramp.inputs["From Max"].default_value = (DOT_RADIUS_PX - DOT_EDGE_PX / 2) / DOT_PITCH_PX
    emission = next(n for n in nodes if n.type == "EMISSION")
    links.new(ramp.outputs["Result"], emission.inputs["Strength"])

    obj = bpy.data.objects.new(PROJECTOR, light)
    scene.collection.objects.link(obj)
    obj.matrix_world = camera_obj.matrix_world.copy()
    return obj, light


def _grey(scene, scratch_dir: str, name: str) -> np.ndarray:
    path = os.path.join(scratch_dir, name)
    with compat.silenced_output():
        compat.render_to_multilayer_exr(scene, path)
    combined, _, _ = render.read_passes(path)
    os.remove(path)
    return combined @ LUMINANCE


def render_ir_pair(scene, camera_obj, view: View, cfg, scratch_dir: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(left, right): (H, W) float32 linear grey infrared images of ``view``. ``cfg`` is the
    ``DepthSensorConfig`` (stereo_baseline_m, stereo_pattern, stereo_samples); ``seed`` draws the
    dot pattern and Cycles' sampling. Call it after the view's colour render, with the scene as that
    render left it (Cycles configured, ``camera_obj`` the scene's camera): the pair has the K the
    camera holds, ``view.intrinsics.K``, or ``lens.ideal.K`` when the colour camera has distortion.

    Blender 4.5's Cycles keeps the sampling tables of the largest sample count a session rendered:
    with stereo_samples above render.samples the colour renders after the first pair get other
    (equally good) noise than without the sensor. 5.0 does not; fewer IR samples never matter."""
    cycles = scene.cycles
    saved_cycles = {key: getattr(cycles, key) for key in ("samples", "use_adaptive_sampling", "use_denoising", "seed")}
    saved_pose = camera_obj.matrix_world.copy()
    lights = {obj.data for obj in scene.objects if obj.type == "LIGHT"}
    saved_energy = {light: light.energy for light in lights}
    backgrounds = ([n for n in scene.world.node_tree.nodes if n.type == "BACKGROUND"]
                   if scene.world is not None and scene.world.node_tree is not None else [])
    saved_strength = [n.inputs["Strength"].default_value for n in backgrounds]
    added = None
    try:
        # Few samples and no denoiser: a real IR image is noisy, and the denoiser would smear the dots
        # differently in the two views (each would be a different guess at the same texture).
        cycles.samples, cycles.use_adaptive_sampling, cycles.use_denoising = cfg.stereo_samples, False, False
        for light in lights:
            light.energy = saved_energy[light] * AMBIENT_IR
        for node, strength in zip(backgrounds, saved_strength):
            node.inputs["Strength"].default_value = strength * AMBIENT_IR
        render.place_camera(camera_obj, view)
        if cfg.stereo_pattern:
            added = _add_projector(scene, camera_obj, seed)
        cycles.seed = seed % 2**31
        left = _grey(scene, scratch_dir, f"ir_left_{view.view_id:03d}.exr")
        shift = np.eye(4)
        shift[0, 3] = cfg.stereo_baseline_m
        camera_obj.matrix_world = Matrix((view.T_world_from_cam @ shift @ T_CV_FROM_BLENDER).tolist())
        cycles.seed = (seed + 1) % 2**31  # the two sensors' noise is independent
        right = _grey(scene, scratch_dir, f"ir_right_{view.view_id:03d}.exr")
    finally:
        if added is not None:
            obj, light = added
            bpy.data.objects.remove(obj, do_unlink=True)
            bpy.data.lights.remove(light)
        for node, strength in zip(backgrounds, saved_strength):
            node.inputs["Strength"].default_value = strength
        for light, energy in saved_energy.items():
            light.energy = energy
        camera_obj.matrix_world = saved_pose
        for key, value in saved_cycles.items():
            setattr(cycles, key, value)
    return left, right
