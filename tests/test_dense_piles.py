"""Dense piles (issue 18): fill by volume in waves, settled before rendering, homogeneous bins.

Real bpy and Bullet at tiny resolution, one view, one sample; expectations are computed here from
the bin's dimensions and the objects' own meshes (trimesh), not taken from the generator.
"""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest
import yaml

from generator.config import validate
from generator.datasets import deepest_penetration
from generator.reader import placements, posed_meshes
from generator.library import resolve
from generator.backend import SceneSkippedWarning
from generator.geometry.bins import bin_mesh
from tests.conftest import REPO, generate_dataset, read_json

RENDER = {"samples": 1, "denoiser": "none", "max_bounces": 2}
TINY_VIEW = {"width": 64, "height": 48, "elevation_deg": [80, 90], "distance_m": [0.9, 1.0]}


def cavity_volume(b: dict) -> float:
    """The bin's inside up to the rim as a frustum (draft walls), from its config numbers; the
    rounded corners take well under 1% of it."""
    depth = b["height_m"] - b["floor_thickness_m"]
    rim = (b["outer_length_m"] / 2 - b["wall_thickness_m"], b["outer_width_m"] / 2 - b["wall_thickness_m"])
    inset = depth * math.tan(math.radians(b["draft_angle_deg"]))
    top, bottom = 4 * rim[0] * rim[1], 4 * (rim[0] - inset) * (rim[1] - inset)
    return depth / 3 * (top + bottom + math.sqrt(top * bottom))


def hull_volumes(library, recipe: dict) -> list[float]:
    return [library.mesh(o["template"], o["dimensions"]).convex_hull.volume for o in recipe["objects"]]


def check_pile(scene: dict, library) -> None:
    """Every wave settled; every kept object rests over the bin's cavity with its centre below the
    rim; the removed ones are at most 1% of those dropped."""
    b = scene["recipe"]["bin"]
    waves = scene["physics"]["waves"]
    assert [w["wave"] for w in waves] == sorted({o["wave"] for o in scene["recipe"]["objects"]})
    assert all(w["settled"] and w["frames"] > 0 for w in waves)
    assert [w["objects"] for w in waves] == [sum(o["wave"] == w["wave"] for o in scene["recipe"]["objects"])
                                             for w in waves]
    dropped = len(scene["recipe"]["objects"])
    assert len(scene["removed"]) <= 0.01 * dropped, scene["removed"]
    container = bin_mesh(b["outer_length_m"], b["outer_width_m"], b["height_m"], b["wall_thickness_m"],
                         b["floor_thickness_m"], b["draft_angle_deg"], b["corner_radius_m"])
    centres = np.array([np.array(o["T_world_from_object"])[:3, 3] for o in scene["objects"]])
    below, rays, _ = container.ray.intersects_location(centres, np.tile([0.0, 0.0, -1.0], (len(centres), 1)),
                                                       multiple_hits=False)
    assert sorted(rays) == list(range(len(centres)))  # straight below each centre: the bin's floor or inner wall
    assert (below[:, 2] < b["height_m"] - 0.001).all()
    assert (centres[:, 2] < b["height_m"]).all(), "the pile grew over the rim"
    # no two objects interpenetrate: no object's vertices lie deep inside another's mesh
    depth, i, j = deepest_penetration(posed_meshes(placements(scene), library))
    assert depth < 0.006, (scene["objects"][i]["instance_id"], scene["objects"][j]["instance_id"], depth)


def test_a_fill_of_0_4_is_dropped_in_waves_and_settles_with_under_1_percent_removed(tmp_path):
    config = validate({"dataset": {"scenes": 1, "views_per_scene": 1, "seed": 5, "min_visible_pixels": 5},
                       "camera": TINY_VIEW, "objects": {"fill": 0.4}, "render": RENDER}, "fill test")
    library = resolve(config)
    generate_dataset(config, tmp_path / "ds")
    scene = read_json(tmp_path / "ds" / "scenes" / "000000" / "scene.json")
    hulls = hull_volumes(library, scene["recipe"])
    cavity = cavity_volume(scene["recipe"]["bin"])
    # objects were added until their hulls reached 40% of the cavity, and not one more
    assert 0.4 * 0.99 <= sum(hulls) / cavity <= (0.4 + hulls[-1] / cavity) * 1.01
    assert len(scene["physics"]["waves"]) >= 2
    check_pile(scene, library)
    manifest = read_json(tmp_path / "ds" / "manifest.json")
    settle = manifest["settle"]
    assert settle["skipped_scenes"] == [] and settle["objects_dropped"] == len(hulls)
    assert settle["frames_total"] == sum(w["frames"] for w in scene["physics"]["waves"])
    assert settle["left_bin_share"] == round(len(scene["removed"]) / len(hulls), 4)
    assert yaml.safe_load((tmp_path / "ds" / "config.yaml").read_text())["objects"]["fill"] == 0.4


def test_a_wave_that_does_not_settle_is_dropped_again_then_the_scene_is_skipped_never_rendered(tmp_path):
    from generator import pipeline
    from generator.blender import backend
    from generator.datasets import validate_dataset

    # 10 frames cannot settle a drop from above the rim (the fall alone takes 12)
    config = validate({"dataset": {"scenes": 2, "views_per_scene": 1, "seed": 1, "min_visible_pixels": 5},
                       "camera": TINY_VIEW, "objects": {"count": [3, 3]}, "physics": {"max_frames": 10, "redrops": 1},
                       "render": RENDER}, "unsettled test")
    out = tmp_path / "ds"
    with pytest.warns(SceneSkippedWarning) as caught:
        summary = generate_dataset(config, out)
    assert [str(w.message) for w in caught] == [f"scene {i} skipped: wave 0 did not settle within 10 frames in 2 drops"
                                                for i in (0, 1)]
    assert summary.images == 0 and summary.annotations == 0
    for scene_id in (0, 1):
        scene_dir = out / "scenes" / f"{scene_id:06d}"
        assert sorted(p.name for p in scene_dir.iterdir()) == ["scene.json", "timing.json"]  # nothing rendered
        record = read_json(scene_dir / "scene.json")
        assert "did not settle" in record["skipped"] and record["images"] == [] and record["objects"] == []
        assert record["physics"]["waves"] == [{"wave": 0, "objects": 3, "frames": 20, "settled": False, "redrops": 1,
                                               "substeps": record["physics"]["waves"][0]["substeps"]}]
    assert read_json(out / "annotations.json")["images"] == []
    settle = read_json(out / "manifest.json")["settle"]
    assert [s["scene_id"] for s in settle["skipped_scenes"]] == [0, 1] and settle["redrops"] == 2
    assert validate_dataset(out) == []
    # a resumed run keeps the skipped scenes as they are: nothing is dropped again
    before = (out / "scenes" / "000000" / "scene.json").read_bytes()
    with warnings.catch_warnings():
        warnings.simplefilter("error", SceneSkippedWarning)
        pipeline.generate(config, resolve(config), out, backend=backend)
    assert (out / "scenes" / "000000" / "scene.json").read_bytes() == before


def test_redrops_differ_from_the_first_drop_and_are_seeded_by_scene_and_attempt():
    from generator.recipe import redrop_spawn, sample_scene_recipe

    config = validate({"objects": {"fill": 0.2}}, "redrop test")
    library = resolve(config)
    recipe = sample_scene_recipe(config, library, 3)
    first = {o.instance_id: (o.spawn_offset, o.spawn_quaternion) for o in recipe.objects if o.wave == 0}
    again = redrop_spawn(config, library, recipe, 0, 1)
    assert set(again) == set(first) and all(again[i] != first[i] for i in first)
    assert again == redrop_spawn(config, library, sample_scene_recipe(config, library, 3), 0, 1)
    assert redrop_spawn(config, library, recipe, 0, 2) != again
    # the new spawn poses keep the rules of the first: over the floor footprint, apart from each other
    import trimesh

    half_x, half_y = recipe.bin.inner_floor_half_extents()
    bounds = []
    for instance_id, (offset, quaternion) in again.items():
        inst = next(o for o in recipe.objects if o.instance_id == instance_id)
        mesh = library.mesh(inst.template, inst.dimensions)
        mesh.apply_transform(trimesh.transformations.quaternion_matrix(quaternion))
        mesh.apply_translation(offset)
        assert (np.abs(mesh.bounds[:, :2]) <= [half_x, half_y]).all() and mesh.bounds[0, 2] >= 0
        bounds.append(mesh.bounds)
    for i, a in enumerate(bounds):
        for b in bounds[i + 1:]:
            assert (a[1] <= b[0]).any() or (b[1] <= a[0]).any()  # their boxes are apart on some axis


HOMOGENEOUS = {
    "dataset": {"scenes": 1, "views_per_scene": 1, "seed": 4, "min_visible_pixels": 5},
    "camera": {"width": 96, "height": 72, "elevation_deg": [85, 90], "distance_m": [0.55, 0.6]},
    "bin": {"outer_length_m": 0.32, "outer_width_m": 0.22, "height_m": 0.15, "corner_radius_m": 0.015},
    "objects": {"fill": 0.4, "classes": {"bracket": 1}},
    # 95 frames are too few for two of this pile's waves (the first takes 99): each is dropped again
    # from seeded spawn poses and then settles, so the cross-process check below covers re-drops too
    "physics": {"max_frames": 95},
    "render": RENDER,
}


def test_a_homogeneous_bin_of_60_brackets_settles_with_redrops_is_labelled_and_deterministic_across_processes(
        tmp_path):
    config = validate(HOMOGENEOUS, "homogeneous test")
    library = resolve(config)
    out = tmp_path / "ds"
    generate_dataset(config, out)
    scene = read_json(out / "scenes" / "000000" / "scene.json")
    assert len(scene["recipe"]["objects"]) >= 60
    assert {o["template"] for o in scene["recipe"]["objects"]} == {"bracket"}
    check_pile(scene, library)
    assert sum(w["redrops"] for w in scene["physics"]["waves"]) >= 1
    coco = read_json(out / "annotations.json")
    assert [c["name"] for c in coco["categories"]] == ["bracket"]
    assert {a["category_id"] for a in coco["annotations"]} == {coco["categories"][0]["id"]}
    # a pile, not a spread: objects lie on one another
    assert len({a["layer"] for a in coco["annotations"]}) >= 2
    assert sum(a["occlusion"] > 0.1 for a in coco["annotations"]) >= 5

    config_file = tmp_path / "homogeneous.yaml"
    config_file.write_text(yaml.safe_dump(HOMOGENEOUS), encoding="utf-8")
    result = subprocess.run([sys.executable, "-m", "generator", "generate", "--config", str(config_file), "--out",
                             str(tmp_path / "cli"), "--quiet"], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr
    for name in ("annotations.json", "scenes/000000/scene.json", "scenes/000000/instance_000.png"):
        assert (tmp_path / "cli" / name).read_bytes() == (out / name).read_bytes(), name


def test_calm_tolerates_jitter_in_place_but_not_drift_or_a_bounce():
    from scipy.spatial.transform import Rotation

    from generator.blender.physics import _calm

    physics = validate({}, "calm test").physics  # 0.02 m/s and 0.3 rad/s over 8 frames at 60 fps
    frames = physics.settle_frames + 1
    rng = np.random.default_rng(0)

    def poses(positions: np.ndarray, rotvecs: np.ndarray) -> np.ndarray:
        T = np.tile(np.eye(4), (len(positions), 1, 1))
        T[:, :3, :3] = Rotation.from_rotvec(rotvecs).as_matrix()
        T[:, :3, 3] = positions
        return T

    # chatter 0.4 mm and 0.4 degrees about one pose: up to 48 mm/s and 0.84 rad/s frame to frame, over both calm speeds
    jitter = poses(rng.choice([-1, 1], (frames, 3)) * 0.0004 / np.sqrt(3),
                   rng.choice([-1, 1], (frames, 3)) * np.radians(0.4) / np.sqrt(3))
    t = np.arange(frames) / physics.fps
    drift = poses(np.outer(t, [0.025, 0, 0]), np.zeros((frames, 3)))  # sliding at 25 mm/s
    turn = poses(np.zeros((frames, 3)), np.outer(t, [0, 0, 0.35]))  # turning at 0.35 rad/s
    # up 4 mm and back down within the window: ends where it began, yet was not at rest
    bounce = poses(np.outer(np.sin(np.pi * t / t[-1]), [0, 0, 0.004]), np.zeros((frames, 3)))
    window = np.stack([jitter, drift, turn, bounce], axis=1)  # (frames, bodies, 4, 4)
    assert _calm(window, physics).tolist() == [True, False, False, False]


def test_one_drop_world_restarts_each_run_from_the_current_poses_and_holds_frozen_bodies_still():
    """The runs of a drop share one rigid-body world: each must start from where the last left the
    bodies (not from Blender's cache of the last run), hold its frozen bodies still, and let a body
    frozen before move again."""
    import bpy
    from mathutils import Vector

    from generator.blender import compat, physics

    compat.reset_to_empty_scene()
    scene = bpy.context.scene
    cfg = validate({}, "drop world test").physics

    def box(name: str, size: tuple, z: float):
        sx, sy, sz = (s / 2 for s in size)
        corners = [(x, y, zz) for x in (-sx, sx) for y in (-sy, sy) for zz in (-sz, sz)]
        faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
        mesh = bpy.data.meshes.new(name)
        mesh.from_pydata(corners, [], faces)
        obj = bpy.data.objects.new(name, mesh)
        scene.collection.objects.link(obj)
        obj.location = (0.0, 0.0, z)
        return obj

    floor = box("floor", (2.0, 2.0, 0.1), -0.05)  # top at z = 0
    a, b = box("a", (0.1, 0.1, 0.1), 0.3), box("b", (0.1, 0.1, 0.1), 0.3)
    b.location.x = 0.4
    bodies = {o.name: physics.BodyParams(mass_kg=1.0, friction=None) for o in (a, b)}
    world = physics.DropWorld(scene, bodies, {floor: "BOX"}, cfg)

    def height(obj) -> float:
        return float(np.array(obj.matrix_world)[2, 3])

    def drop(dynamic: list, frozen: list) -> None:
        report = physics.simulate_wave(world, dynamic, frozen, 0, 0.1, lambda p: np.zeros(len(p), bool))
        assert report.settled

    try:
        drop([a, b], [])
        assert height(a) == pytest.approx(0.05, abs=0.003) and height(b) == pytest.approx(0.05, abs=0.003)
        # a is lifted into the air and frozen there; b is lifted above it: b must land on a, which
        # must not move (from the cached run, b would stay on the floor)
        a.matrix_world.translation = (0.0, 0.0, 0.4)
        b.matrix_world.translation = (0.0, 0.0, 0.6)
        drop([b], [a])
        assert height(a) == pytest.approx(0.4, abs=1e-6)
        assert height(b) == pytest.approx(0.5, abs=0.003)
        b.matrix_world.translation = (0.4, 0.0, 0.3)  # beside a, which now moves again: both fall
        drop([a, b], [])
        assert height(a) == pytest.approx(0.05, abs=0.003) and height(b) == pytest.approx(0.05, abs=0.003)
        # the same bodies and types again (a re-drop): b, put above a, lands on it
        b.matrix_world.translation = a.matrix_world.translation + Vector((0.0, 0.0, 0.2))
        drop([a, b], [])
        assert height(b) == pytest.approx(0.15, abs=0.004)
    finally:
        world.close()
    assert scene.rigidbody_world is None
    final = [height(a), height(b)]
    scene.frame_set(40)  # plain transforms now: no frame moves them
    assert [height(a), height(b)] == final
