"""Structured-light depth sensor (generator/sensors/structured_light.py) on scenes built for it: ground truth
rasterised with generator/labels/raster.py, each property checked against an independent computation
(the noise model's formula with the plane's analytic normal, the projector's shadow band by similar
triangles, the disparity grid, the configured shares)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from generator.errors import ConfigError
from generator.geometry.camera import backproject, look_at
from generator.config import DepthSensorConfig
from generator.geometry.raster import mesh_depth_in_camera
from generator.sensors.structured_light import depth_behind, material_effects, structured_light_depth

WIDTH, HEIGHT = 160, 120


def _K(f: float, width: int = WIDTH, height: int = HEIGHT) -> np.ndarray:
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])


def _quad(corners) -> trimesh.Trimesh:
    return trimesh.Trimesh(np.asarray(corners, float), [[0, 1, 2], [0, 2, 3]], process=False)


def _box(extents, centre) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=extents)
    box.apply_translation(centre)
    return box


def _floor(half: float = 2.0) -> trimesh.Trimesh:
    return _quad([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]])


def _down(height_m: float = 1.0) -> np.ndarray:
    """T_cam_from_world of a camera above the origin looking down: camera +x is world +x."""
    return np.linalg.inv(look_at([0.0, 0.0, height_m], [0.0, 0.0, 0.0]))


def _render(meshes: dict, bin_mesh, K, T, width: int = WIDTH, height: int = HEIGHT):
    """Ground truth as the renderer gives it: planar depth (float32, 0 = no hit) and instance map."""
    nearest = mesh_depth_in_camera(bin_mesh.vertices, bin_mesh.faces, K, T, width, height, cull_back_faces=False)
    ids = np.zeros((height, width), np.uint16)
    for instance_id, mesh in meshes.items():
        alone = mesh_depth_in_camera(mesh.vertices, mesh.faces, K, T, width, height)
        nearer = alone < nearest
        nearest = np.where(nearer, alone, nearest)
        ids[nearer] = instance_id
    return np.where(np.isfinite(nearest), nearest, 0.0).astype(np.float32), ids


def _rng(seed: int = 7) -> np.random.Generator:
    return np.random.default_rng([seed, 0, 0, 11])


def _tilted_plane():
    """Camera frame = world frame; the plane z = 1 + y fills the image with depths 0.625 .. 2.5 m."""
    plane = _quad([[-3, -0.5, 0.5], [3, -0.5, 0.5], [3, 2, 3], [-3, 2, 3]])
    K, T = _K(100.0), np.eye(4)
    depth, ids = _render({}, plane, K, T)
    return plane, K, T, depth, ids


def test_axial_noise_std_matches_the_configured_sigma_in_bins_of_depth():
    # Quantisation is switched off here (its error is not Gaussian); the disparity test checks it.
    # The angle coefficient is ten times the default so that its term is a sizeable part of sigma.
    a, b, z0, c = 0.0012, 0.0019, 0.4, 0.001
    cfg = DepthSensorConfig(model="structured_light", axial_noise=(a, b, z0), axial_noise_angle=c,
                            disparity_step_px=0.0)
    plane, K, T, depth, ids = _tilted_plane()
    assert depth.min() > 0.6 and depth.max() < 2.6
    sensor = structured_light_depth(depth, ids, K, T, {}, plane, [], [], cfg, _rng())
    assert (sensor > 0).all()
    # sigma from the plane's analytic normal (0, 1, -1) / sqrt 2 and each pixel centre's ray
    u, v = np.meshgrid(np.arange(WIDTH) + 0.5, np.arange(HEIGHT) + 0.5)
    ray = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    cosine = np.abs(ray @ np.array([0.0, 1.0, -1.0]) / np.sqrt(2)) / np.linalg.norm(ray, axis=-1)
    theta = np.arccos(cosine)
    z = depth.astype(float)
    sigma = a + b * (z - z0) ** 2 + c / np.sqrt(z) * theta ** 2 / (np.pi / 2 - theta) ** 2
    error = sensor.astype(float) - z
    edges = np.quantile(z, np.linspace(0, 1, 7))
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (z >= lo) & (z <= hi)
        measured, predicted = error[sel].std(), np.sqrt((sigma[sel] ** 2).mean())
        assert abs(measured / predicted - 1) < 0.1, (lo, hi, measured, predicted)
        assert abs(error[sel].mean()) < 4 * predicted / np.sqrt(sel.sum())


def test_disparities_lie_on_the_step_grid_and_depths_outside_the_range_return_nothing():
    cfg = DepthSensorConfig(model="structured_light", range_m=(0.3, 2.0))
    plane, K, T, depth, ids = _tilted_plane()
    sensor = structured_light_depth(depth, ids, K, T, {}, plane, [], [], cfg, _rng())
    returned = sensor > 0
    assert returned[depth < 1.9].all() and not returned[depth > 2.05].any()
    steps = K[0, 0] * cfg.projector_baseline_m / sensor[returned].astype(float) / cfg.disparity_step_px
    assert np.abs(steps - np.rint(steps)).max() < 1e-3
    # the grid is coarse at range: neighbouring returns share few distinct values
    far = returned & (depth > 1.5)
    assert len(np.unique(sensor[far])) < far.sum() / 10


# A box 0.1 m wide (x from -0.2 to -0.1), 0.3 m tall and long in y, on the floor, 1 m below the camera.
BOX_X0, BOX_X1, BOX_H, CAMERA_H = -0.2, -0.1, 0.3, 1.0


def _box_on_floor():
    box = _box((BOX_X1 - BOX_X0, 4.0, BOX_H), ((BOX_X0 + BOX_X1) / 2, 0.0, BOX_H / 2))
    K, T = _K(200.0), _down(CAMERA_H)
    depth, ids = _render({1: box}, _floor(), K, T)
    return {1: box}, K, T, depth, ids


def _geometry_only(**extra) -> DepthSensorConfig:
    return DepthSensorConfig(model="structured_light", axial_noise=(0.0, 0.0, 0.4), axial_noise_angle=0.0,
                             disparity_step_px=0.0, **{"lateral_noise_px": (0.0, 0.0), **extra})


def _shift_x(mask: np.ndarray, by: int) -> np.ndarray:
    out = np.zeros_like(mask)
    if by > 0:
        out[:, by:] = mask[:, :-by]
    else:
        out[:, :by] = mask[:, -by:]
    return out


def test_projector_shadow_holes_fall_in_the_band_the_projector_geometry_gives():
    # Lateral and axial noise and quantisation are off: this checks the shadow geometry alone.
    meshes, K, T, depth, ids = _box_on_floor()
    cfg = _geometry_only()
    sensor = structured_light_depth(depth, ids, K, T, meshes, _floor(), [], [], cfg, _rng())
    # The projector (x = b, height h) grazes the box's top edge (x0, H): its ray meets the floor at
    # x = b + (x0 - b) h / (h - H). The camera (x = 0) sees the floor from x0 h / (h - H) leftwards.
    b, s = cfg.projector_baseline_m, CAMERA_H / (CAMERA_H - BOX_H)
    band = (b + (BOX_X0 - b) * s, BOX_X0 * s)
    x = backproject(depth, K, np.linalg.inv(T))[..., 0]
    expected = (ids == 0) & (x >= band[0]) & (x <= band[1])
    assert (expected.sum(axis=1) >= 5).all()  # about 6 pixels wide in every row
    holes = sensor == 0
    widened = expected | _shift_x(expected, 1) | _shift_x(expected, -1)
    narrowed = expected & _shift_x(expected, 1) & _shift_x(expected, -1)
    assert not (holes & ~widened).any()  # nowhere else
    assert holes[narrowed].all()
    assert np.array_equal(sensor[~holes], depth[~holes])  # with the noise off, other pixels are exact


def test_lateral_noise_moves_depth_edges_only():
    meshes, K, T, depth, ids = _box_on_floor()
    still = structured_light_depth(depth, ids, K, T, meshes, _floor(), [], [], _geometry_only(), _rng())
    jittered = structured_light_depth(depth, ids, K, T, meshes, _floor(), [], [],
                                      _geometry_only(lateral_noise_px=(0.8, 0.035)), _rng())
    changed = still != jittered
    assert changed.sum() > 50
    # Edges: 4-neighbours of which one returns and the other not, or whose depths differ by 1 cm.
    edge = np.zeros_like(changed)
    for axis in (0, 1):
        a, b = np.moveaxis(still, axis, 0)[:-1], np.moveaxis(still, axis, 0)[1:]
        step = ((a > 0) != (b > 0)) | (np.abs(a - b) > 0.01)
        np.moveaxis(edge, axis, 0)[:-1] |= step
        np.moveaxis(edge, axis, 0)[1:] |= step
    # Every changed pixel lies within 6 pixels (over 4 sigma) of an edge and holds a value that an
    # unjittered pixel within that reach holds.
    reach = 6
    near_edge = np.zeros_like(changed)
    found = np.zeros_like(changed)
    padded_edge = np.pad(edge, reach)
    padded = np.pad(still, reach, constant_values=np.nan)
    for dy in range(-reach, reach + 1):
        for dx in range(-reach, reach + 1):
            rows, cols = slice(reach + dy, reach + dy + HEIGHT), slice(reach + dx, reach + dx + WIDTH)
            near_edge |= padded_edge[rows, cols]
            found |= padded[rows, cols] == jittered
    assert near_edge[changed].all()
    assert found[changed].all()


def _clear_and_metal_scene():
    """A floor 1 m below the camera, a clear box (id 1, top 0.9 m away) and a metal box (id 2)."""
    meshes = {1: _box((0.4, 0.4, 0.1), (0.0, -0.05, 0.05)), 2: _box((0.1, 0.1, 0.1), (0.3, 0.2, 0.05))}
    K, T = _K(200.0), _down(1.0)
    depth, ids = _render(meshes, _floor(), K, T)
    return meshes, K, T, depth, ids


def test_a_clear_object_returns_what_lies_behind_it_or_nothing_never_its_own_surface():
    meshes, K, T, depth, ids = _clear_and_metal_scene()
    cfg = DepthSensorConfig(model="structured_light", metal_hole_share=0.3)
    sensor = structured_light_depth(depth, ids, K, T, meshes, _floor(), [1], [2], cfg, _rng())
    behind = depth_behind(K, T, WIDTH, HEIGHT, meshes, [1], _floor())
    clear = ids == 1
    assert clear.sum() > 5000
    assert np.allclose(depth[clear], 0.9, atol=1e-4) and np.allclose(behind[clear], 1.0, atol=1e-4)
    returned = clear & (sensor > 0)
    # noise (sigma 1.9 mm at 1 m) plus half a disparity step (4.2 mm here) stays within 2 cm
    assert np.abs(sensor[returned] - behind[returned]).max() < 0.02
    assert returned.sum() / clear.sum() == pytest.approx(cfg.transparent_behind_share, abs=0.1)


def test_metal_holes_and_outliers_come_at_the_configured_shares_in_patches():
    cfg = DepthSensorConfig(model="structured_light", metal_hole_share=0.3, metal_outlier_share=0.05,
                            outlier_m=0.05, blob_px=6)
    height, width = 240, 320
    ids = np.ones((height, width), np.uint16)
    surface = np.ones((height, width), np.float32)
    out = material_effects(surface, np.zeros_like(surface), ids, [], [1], cfg, _rng())
    holes, outliers = out == 0, (out != 0) & (out != 1)
    assert holes.mean() == pytest.approx(0.3, abs=0.04)
    assert outliers.mean() == pytest.approx(0.05, abs=0.02)
    assert np.abs(out[outliers] - 1).max() <= 0.05 + 1e-6
    # patches, not salt and pepper: most holes have holes on all four sides (independent pixels: 0.3^4)
    inner = holes[1:-1, 1:-1]
    surrounded = inner & holes[:-2, 1:-1] & holes[2:, 1:-1] & holes[1:-1, :-2] & holes[1:-1, 2:]
    assert surrounded.sum() / inner.sum() > 0.5
    # a transparent object's pixels: behind or nothing, at the configured share
    out = material_effects(surface, np.full_like(surface, 1.5), ids, [1], [], cfg, _rng())
    assert np.isin(out, [0.0, 1.5]).all()
    assert (out > 0).mean() == pytest.approx(cfg.transparent_behind_share, abs=0.04)


def test_the_seed_gives_identical_sensor_depth_and_another_seed_another():
    meshes, K, T, depth, ids = _clear_and_metal_scene()
    cfg = DepthSensorConfig(model="structured_light")
    runs = [structured_light_depth(depth, ids, K, T, meshes, _floor(), [1], [2], cfg, _rng(seed)).tobytes()
            for seed in (7, 7, 8)]
    assert runs[0] == runs[1] and runs[0] != runs[2]


def test_bad_input_is_one_config_error():
    meshes, K, T, depth, ids = _clear_and_metal_scene()
    cfg = DepthSensorConfig(model="structured_light")
    with pytest.raises(ConfigError, match="does not match"):
        structured_light_depth(depth[:-1], ids, K, T, meshes, _floor(), [1], [2], cfg, _rng())
    with pytest.raises(ConfigError, match="both transparent and metal"):
        material_effects(depth, depth, ids, [1, 2], [2], cfg, _rng())


def test_a_640x480_view_of_20_objects_has_its_shadows_left_of_the_casters():
    """Returns near the truth off clear and metal objects, and holes on the floor only where an object
    that casts a shadow (not a clear one) stands to the right within the disparity gap between its top
    and the floor, fx b (1/z_top - 1/z_floor): the projector lights the scene from the camera's right."""
    meshes = {}
    grid = [(x, y) for x in np.linspace(-0.4, 0.4, 5) for y in np.linspace(-0.27, 0.27, 4)]
    for k, (x, y) in enumerate(grid):
        if k % 2:
            mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
            mesh.apply_translation((x, y, 0.04))
        else:
            mesh = _box((0.08, 0.06, 0.05 + 0.01 * k), (x, y, (0.05 + 0.01 * k) / 2))
        meshes[k + 1] = mesh
    fx, camera_height = 600.0, 1.0
    K, T = _K(fx, 640, 480), _down(camera_height)
    depth, ids = _render(meshes, _floor(), K, T, 640, 480)
    clear, metal = [3, 8], [5, 12, 17]
    cfg = DepthSensorConfig(model="structured_light")
    sensor = structured_light_depth(depth, ids, K, T, meshes, _floor(), clear, metal, cfg, _rng())
    assert sensor.dtype == np.float32 and sensor.shape == (480, 640)
    plain = (sensor > 0) & ~np.isin(ids, clear + metal)
    # noise (under 2 mm sigma near 1 m) and half a disparity step (1.2 mm at 1 m) away from the truth,
    # except where lateral noise moved an edge
    close = np.abs(sensor - depth)[plain] < 0.01
    assert close.mean() > 0.97
    shadowed = (ids == 0) & (sensor == 0)
    assert 0.005 < shadowed.sum() / (ids == 0).sum() < 0.2
    # Shadows alone (lateral noise, which also spreads the clear objects' holes, off): a floor pixel is a
    # hole only with a caster to its right within the gap, and the floor just right of a caster is lit.
    geometric = structured_light_depth(depth, ids, K, T, meshes, _floor(), clear, metal,
                                       cfg.model_copy(update={"lateral_noise_px": (0.0, 0.0)}), _rng())
    holes = (ids == 0) & (geometric == 0)
    casters = (ids > 0) & ~np.isin(ids, clear)
    gap = int(np.ceil(fx * cfg.projector_baseline_m * (1 / depth[casters].min() - 1 / camera_height)))
    before = np.cumsum(casters, axis=1)
    caster_to_the_right = np.pad(before, ((0, 0), (0, gap)), mode="edge")[:, gap:] > before
    assert holes.sum() > 1000 and caster_to_the_right[holes].all()
    right_of_a_caster = (ids == 0) & np.roll(casters, 1, axis=1) & ~caster_to_the_right
    assert right_of_a_caster.sum() > 100 and (geometric[right_of_a_caster] > 0).all()


def test_a_sheet_over_a_box_is_seen_and_casts_its_shadow_with_rigid_objects_in_the_scene():
    from generator.geometry.raster import TWO_SIDED

    # a film (open, two-sided) 0.2 m above the floor over a box 0.1 m tall, beside a second box
    sheet = _quad([[-0.2, -0.2, 0.2], [0.2, -0.2, 0.2], [0.2, 0.2, 0.2], [-0.2, 0.2, 0.2]])
    sheet.metadata[TWO_SIDED] = True
    meshes = {1: _box((0.1, 0.1, 0.1), (0.0, 0.0, 0.05)), 2: _box((0.1, 0.1, 0.1), (0.5, 0.0, 0.05)), 3: sheet}
    K, T = _K(200.0), _down(1.0)
    behind = depth_behind(K, T, WIDTH, HEIGHT, meshes, [2], _floor())
    # the film's pixels (|x|, |y| < 0.2 m at 0.8 m: within 50 px of the centre) are 0.8 m away, not
    # the box under it (0.9 m) nor the floor (1 m)
    middle = behind[HEIGHT // 2 - 40:HEIGHT // 2 + 40, WIDTH // 2 - 40:WIDTH // 2 + 40]
    assert np.allclose(middle, 0.8, atol=1e-6)
    # the projector 0.1 m along +x: the film's edge (x = -0.2 at 0.8 m) shadows the floor from
    # x = 0.1 - 0.3 * 1 / 0.8 = -0.275 to where the camera's view of the floor begins past the film
    # (x = -0.2 / 0.8 = -0.25); the pixel centre at x = -0.2625 lies in that band, -0.3025 beyond it
    cfg = DepthSensorConfig(model="structured_light", projector_baseline_m=0.1, axial_noise=(0.0, 0.0, 0.0))
    depth, ids = _render(meshes, _floor(), K, T)
    sensor = structured_light_depth(depth, ids, K, T, meshes, _floor(), [], [], cfg, _rng())
    row = HEIGHT // 2
    shadowed, lit = (int(round(WIDTH / 2 + 200.0 * x - 0.5)) for x in (-0.2625, -0.3025))
    assert depth[row, shadowed] == pytest.approx(1.0) and depth[row, lit] == pytest.approx(1.0)
    assert sensor[row, shadowed] == 0.0 and sensor[row, lit] > 0.0
