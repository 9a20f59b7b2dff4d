"""Active stereo: semi-global matching on a synthetic pair, and the infrared pair rendered by Cycles."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from generator.config import validate
from generator.sensors.stereo import disparity_range, stereo_depth

K_SYNTH = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
BASELINE = 0.06  # with fx 200 px: 12 px of disparity at 1 m


def _texture(rng, shape):
    return cv2.GaussianBlur(rng.random(shape).astype(np.float32), (0, 0), 0.8)


def test_a_textured_plane_and_a_box_in_front_give_their_depths_and_an_occlusion_band():
    """Left pixel x sees what the right camera sees at x - d (d = fx b / z). A plane at 1 m (d = 12)
    and, in front, a box face at 0.6 m (d = 20) over columns 90..129: the plane's band just left of
    the box (columns 82..89) is hidden from the right camera by the box."""
    rng = np.random.default_rng(3)
    height, width, d_plane, d_box, box = 120, 160, 12, 20, (90, 130)
    plane, face = _texture(rng, (height, width + 64)), _texture(rng, (height, width + 64))
    columns = np.arange(width)
    left = np.where((columns >= box[0]) & (columns < box[1]), face[:, columns], plane[:, columns])
    # the right pixel x' sees the box where x' + d_box lies on it, else the plane point left pixel x' + d_plane sees
    on_box = (columns + d_box >= box[0]) & (columns + d_box < box[1])
    right = np.where(on_box, face[:, np.clip(columns + d_box, 0, width + 63)], plane[:, columns + d_plane])
    cfg = validate({"sensor": {"depth": {"model": "stereo", "range_m": [0.4, 4.0]}}}, "stereo").sensor.depth
    depth = stereo_depth(left, right, K_SYNTH, BASELINE, cfg)
    assert depth.dtype == np.float32 and depth.shape == (height, width)

    min_d, num_d = disparity_range(200.0, BASELINE, cfg.range_m)
    assert (min_d, num_d) == (3, 32)  # 200 * 0.06 / 4 m = 3 px ... 30 px at 0.4 m
    assert not depth[:, :min_d + num_d].any()  # no partner column over the search range: holes
    rows = slice(8, height - 8)  # the block's reach from the top and bottom rows
    z_plane, z_box = 200 * BASELINE / d_plane, 200 * BASELINE / d_box
    for cols, z in ((slice(min_d + num_d, 80), z_plane), (slice(box[0] + 3, box[1] - 3), z_box),
                    (slice(box[1] + 3, width - 3), z_plane)):
        region = depth[rows, cols]
        assert (region > 0).mean() > 0.95 and np.abs(np.median(region[region > 0]) - z) < 0.005 * z, (cols, z)
    occluded = depth[rows, box[0] - (d_box - d_plane) + 1:box[0] - 1]
    assert (occluded == 0).mean() > 0.8  # the left-right check finds no consistent match there


def test_bad_stereo_input_is_one_config_error():
    from generator.errors import ConfigError

    cfg = validate({}, "stereo").sensor.depth
    with pytest.raises(ConfigError, match="two \\(H, W\\) images"):
        stereo_depth(np.zeros((10, 20)), np.zeros((10, 21)), K_SYNTH, BASELINE, cfg)
    with pytest.raises(ConfigError, match="leave nothing"):  # 200 * 0.06 / 0.3 m = 40 px of a 32 px image
        stereo_depth(np.zeros((24, 32)), np.zeros((24, 32)), K_SYNTH, BASELINE, cfg)


# --- the infrared pair rendered by Cycles ----------------------------------------------------------

STEREO_CONFIG = {
    "dataset": {"scenes": 1, "views_per_scene": 1, "seed": 11},
    "camera": {"width": 160, "height": 120, "focal_length_mm": 6.0, "elevation_deg": [80, 90],
               "distance_m": [0.9, 0.9]},
    "objects": {"count": [4, 4], "classes": {"box": 1, "can": 1}},
    # no more IR samples than colour ones: Blender 4.5's Cycles keeps the sampling tables of the
    # largest count a session has rendered, which would change the colour renders after the pair
    "render": {"samples": 4, "denoiser": "none", "max_bounces": 2},
    "sensor": {"depth": {"model": "stereo", "stereo_samples": 4, "range_m": [0.5, 1.5]}},
}


def _state(scene, camera) -> dict:
    """What the IR pair must leave as it found it."""
    import bpy

    world = [n.inputs["Strength"].default_value for n in scene.world.node_tree.nodes if n.type == "BACKGROUND"]
    return {"objects": sorted(bpy.data.objects.keys()), "lights": sorted((l.name, l.energy) for l in bpy.data.lights),
            "images": sorted(bpy.data.images.keys()), "world": world, "camera": [list(r) for r in camera.matrix_world],
            "cycles": [getattr(scene.cycles, k) for k in ("samples", "use_adaptive_sampling", "use_denoising", "seed")]}


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    from generator.blender import backend, render
    from generator.blender.stereo import render_ir_pair
    from generator.library import resolve
    from generator.recipe import sample_scene_recipe

    scratch = str(tmp_path_factory.mktemp("stereo"))
    config = validate(STEREO_CONFIG, "stereo test")
    library = resolve(config)
    recipe = sample_scene_recipe(config, library, 0)
    scene, _, _ = backend.build_and_drop(recipe, config, library)
    view = recipe.views[0]
    colour = next(backend.render_views(scene, recipe, config, scratch))
    camera = scene.objects[render.RENDER_CAMERA]
    before = _state(scene, camera)
    cfg = config.sensor.depth
    pattern = render_ir_pair(scene, camera, view, cfg, scratch, seed=5)
    again = render_ir_pair(scene, camera, view, cfg, scratch, seed=5)
    other_seed = render_ir_pair(scene, camera, view, cfg, scratch, seed=6)
    after = _state(scene, camera)
    colour_after = render.render_view(scene, camera, view, scratch, config.camera, recipe.bin)
    return {"cfg": cfg, "K": view.intrinsics.K, "colour": colour, "colour_after": colour_after, "before": before,
            "after": after, "pattern": pattern, "again": again, "other_seed": other_seed}


def _away_from_edges(depth: np.ndarray, reach: int = 3) -> np.ndarray:
    """Pixels farther than ``reach`` from a depth step (where SGBM smears one side over the other)."""
    steps = np.abs(cv2.Laplacian(depth.astype(np.float64), cv2.CV_64F)) > 0.01
    return cv2.dilate(steps.astype(np.uint8), np.ones((2 * reach + 1,) * 2)) == 0


def test_stereo_depth_of_the_rendered_pair_matches_the_ground_truth(rendered):
    cfg, K, gt = rendered["cfg"], rendered["K"], rendered["colour"].depth
    left, right = rendered["pattern"]
    assert left.shape == right.shape == gt.shape and left.dtype == np.float32
    depth = stereo_depth(left, right, K, cfg.stereo_baseline_m, cfg)
    min_d, num_d = disparity_range(K[0, 0], cfg.stereo_baseline_m, cfg.range_m)
    seen = _away_from_edges(gt) & (gt > 0)
    seen[:6], seen[-6:], seen[:, :min_d + num_d + 3], seen[:, -3:] = False, False, False, False
    matched = seen & (depth > 0)
    error = np.abs(depth[matched] - gt[matched]) / gt[matched]
    print(f"matched {matched.sum() / seen.sum():.3f}, median error {np.median(error):.4f}")
    # D415-class: 55 mm baseline, 12 px of disparity at 0.9 m here; 2.5 % is 0.3 px
    assert matched.sum() > 0.9 * seen.sum() and np.median(error) < 0.025
    assert not depth[:, :min_d + num_d].any()


# A box on a plane, built by hand so the depth and the occlusion follow from geometry alone: a plain
# grey 0.2 m box 0.3 m tall at x = 0.1 m on a plain floor, seen straight down from 1 m.
BOX_X, BOX_HALF, BOX_TOP, CAMERA_Z = 0.1, 0.1, 0.3, 1.0
BOX_SCENE = {"camera": {"width": 160, "height": 120, "focal_length_mm": 6.0},
             "render": {"samples": 2, "denoiser": "none", "max_bounces": 2},
             "sensor": {"depth": {"model": "stereo", "stereo_samples": 4, "range_m": [0.5, 1.5]}}}


@pytest.fixture(scope="module")
def box_on_plane(tmp_path_factory):
    import bpy
    from mathutils import Matrix

    from generator.blender import compat, render
    from generator.blender.stereo import render_ir_pair
    from generator.geometry.camera import T_CV_FROM_BLENDER, intrinsics_from_config, look_at
    from generator.recipe import View

    scratch = str(tmp_path_factory.mktemp("stereo_box"))
    config = validate(BOX_SCENE, "box on a plane")
    with compat.silenced_output():
        compat.reset_to_empty_scene()
    scene = bpy.context.scene
    render.configure_cycles(scene, config.render, seed=0)
    bpy.ops.mesh.primitive_plane_add(size=4.0)
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=(BOX_X, 0.0, BOX_TOP / 2),
                                    scale=(2 * BOX_HALF, 2 * BOX_HALF, BOX_TOP))
    light = bpy.data.objects.new("lamp", bpy.data.lights.new("lamp", type="AREA"))
    light.data.energy, light.data.size = 30.0, 1.0
    light.matrix_world = Matrix.Translation((0.0, 0.3, 1.5))
    scene.collection.objects.link(light)
    scene.world = bpy.data.worlds.new("world")
    intr = intrinsics_from_config(config.camera)
    camera = render.create_camera(scene, intr, config.camera)
    view = View(0, intr, look_at(np.array([0.0, 0.0, CAMERA_Z]), np.zeros(3)))
    camera.matrix_world = Matrix((view.T_world_from_cam @ T_CV_FROM_BLENDER).tolist())
    cfg = config.sensor.depth
    return {"cfg": cfg, "K": intr.K, "view": view,
            "pattern": render_ir_pair(scene, camera, view, cfg, scratch, seed=2),
            "passive": render_ir_pair(scene, camera, view, cfg.model_copy(update={"stereo_pattern": False}),
                                      scratch, seed=2)}


def _box_geometry(K: np.ndarray, baseline: float, shape) -> tuple[np.ndarray, np.ndarray]:
    """(true depth, occluded): the camera looks along world -z with image x along world +x, so a
    pixel's ray leaves at (x, -y, -1) per metre of depth in world axes. The box top is seen where
    the ray meets it; the floor elsewhere (from straight above the walls face away). A floor point
    is occluded when the segment from the right camera to it passes through the box."""
    v, u = np.mgrid[0:shape[0], 0:shape[1]] + 0.5
    x, y = (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]
    top_z = CAMERA_Z - BOX_TOP
    on_top = (np.abs(x * top_z - BOX_X) < BOX_HALF) & (np.abs(y * top_z) < BOX_HALF)
    depth = np.where(on_top, top_z, CAMERA_Z)
    floor_x, floor_y = x * CAMERA_Z, -y * CAMERA_Z
    occluded = np.zeros(shape, bool)
    for s in np.linspace(top_z / CAMERA_Z, 1.0, 101):  # the part of the segment below the box top
        px, py = baseline + s * (floor_x - baseline), s * floor_y
        occluded |= (np.abs(px - BOX_X) < BOX_HALF) & (np.abs(py) < BOX_HALF)
    return depth, occluded & ~on_top


def test_the_box_leaves_its_occlusion_band_as_holes_and_the_pattern_textures_the_plain_floor(box_on_plane):
    cfg, K = box_on_plane["cfg"], box_on_plane["K"]
    truth, occluded = _box_geometry(K, cfg.stereo_baseline_m, (120, 160))
    min_d, num_d = disparity_range(K[0, 0], cfg.stereo_baseline_m, cfg.range_m)
    usable = np.zeros_like(occluded)
    usable[6:-6, min_d + num_d + 3:-3] = True
    depth = {name: stereo_depth(*box_on_plane[name], K, cfg.stereo_baseline_m, cfg) for name in ("pattern", "passive")}
    band = occluded & usable
    assert band.sum() > 200  # about 4.7 px wide (fx b (1/0.7 - 1/1)) along the box's 57 px left side
    flat = usable & ~occluded & _away_from_edges(truth)
    band_holes, flat_holes = (depth["pattern"][band] == 0).mean(), (depth["pattern"][flat] == 0).mean()
    print("holes in the band", band_holes, "elsewhere", flat_holes)
    # the left-right check leaves most of the band empty; SGBM's smoothing fills the rest (a pixel of
    # the box top smeared over the band's edge, the floor carried into it)
    assert band_holes > 0.4 and band_holes > 10 * flat_holes
    error = np.abs(depth["pattern"][flat] - truth[flat]) / truth[flat]
    holes = {name: (d[flat & (truth == CAMERA_Z)] == 0).mean() for name, d in depth.items()}
    print("matched", (depth["pattern"][flat] > 0).mean(), "median error", np.median(error[depth["pattern"][flat] > 0]))
    assert (depth["pattern"][flat] > 0).mean() > 0.95 and np.median(error[depth["pattern"][flat] > 0]) < 0.01
    # without the dots the plain floor gives the matcher nothing to hold on to: holes, and guesses
    floor = flat & (truth == CAMERA_Z)
    astray = {name: (np.abs(d[floor] - CAMERA_Z) > 0.05 * CAMERA_Z).mean() for name, d in depth.items()}
    print("floor holes", holes, "holes or 5 % off", astray)
    assert holes["passive"] > 0.15 and holes["passive"] > 10 * holes["pattern"], holes
    assert astray["passive"] > 0.5 and astray["pattern"] < 0.05, astray


def test_the_ir_pair_leaves_the_scene_as_it_found_it_and_repeats_with_its_seed(rendered):
    assert rendered["after"] == rendered["before"]
    before, after = rendered["colour"], rendered["colour_after"]
    assert np.array_equal(before.rgb, after.rgb) and np.array_equal(before.depth, after.depth)
    assert np.array_equal(before.instance_map, after.instance_map)
    for a, b in zip(rendered["pattern"], rendered["again"]):
        assert np.array_equal(a, b)
    # another seed draws other dots (and other sampling noise)
    assert np.abs(rendered["pattern"][0] - rendered["other_seed"][0]).mean() > 0.2 * rendered["pattern"][0].mean()
