"""Deformable items in the drop (real bpy, Blender's cloth solver): a shipped pouch drapes over a box
without passing through it, a rigid part dropped after it lands on it, and the same recipe gives
the same deformed vertices in another process. One pouch and two boxes: each drop takes seconds."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh

from generator.config import validate
from generator.library import resolve
from generator.recipe import sample_scene_recipe

REPO = Path(__file__).resolve().parent.parent
BOX_DIMS = {"length_m": 0.08, "width_m": 0.06, "height_m": 0.05}  # the pouch overhangs it
PART_DIMS = {"length_m": 0.06, "width_m": 0.04, "height_m": 0.025}
# A sheet keeps Blender's collision distance (its thickness_m, 1.5 mm for the pouch, plus the
# collider's 1 mm) from what it lies on: a vertex is never meant to be inside the box. 1 mm of the
# distance may be given up to the solver's last step before the collision pass pushes it back out.
PENETRATION_TOLERANCE_M = 0.001
CONFIG = {"dataset": {"scenes": 1, "views_per_scene": 1, "seed": 3},
          "objects": {"classes": {"box": 1, "pouch": 1}, "count": [4, 4]}}


def pouch_recipe(config, library):
    """A scene of three: a box on the floor (wave 0), a pouch over it (wave 1, lying as the recipe
    spawns it), a small box on top (wave 2); each spawned just above the one below, over the bin's
    centre."""
    recipe = next(r for r in (sample_scene_recipe(config, library, k) for k in range(20))
                  if {"box", "pouch"} <= {i.template for i in r.objects})
    cx, cy = recipe.bin.centre_xy()
    rigid, sheet = (next(i for i in recipe.objects if i.template == name) for name in ("box", "pouch"))
    flat = (1.0, 0.0, 0.0, 0.0)
    objects = [replace(rigid, instance_id=1, dimensions=BOX_DIMS, wave=0, spawn_offset=(cx, cy, 0.03),
                       spawn_quaternion=flat),
               replace(sheet, instance_id=2, wave=1, spawn_offset=(cx + 0.005, cy, 0.02)),
               replace(rigid, instance_id=3, dimensions=PART_DIMS, wave=2, spawn_offset=(cx, cy, 0.03),
                       spawn_quaternion=flat)]
    return replace(recipe, objects=objects, spawn_base="pile")


def drop():
    from generator.blender import backend

    config = validate(CONFIG, "pouch test")
    library = resolve(config)
    recipe = pouch_recipe(config, library)
    _, result, _ = backend.build_and_drop(recipe, config, library)
    return recipe, library, result


@pytest.fixture(scope="module")
def dropped():
    return drop()


def posed(library, instance, pose) -> trimesh.Trimesh:
    mesh = library.mesh(instance.template, instance.dimensions).copy()
    mesh.apply_transform(pose)
    return mesh


def test_a_pouch_dropped_on_a_box_ends_on_top_of_it_not_through_it(dropped):
    recipe, library, result = dropped
    assert [w.get("deformable", False) for w in result.waves] == [False, True, False]
    assert all(w["settled"] for w in result.waves) and result.removed == []
    box = posed(library, recipe.objects[0], result.poses[1])
    vertices = result.deformed[2]
    rest = library.mesh("pouch", recipe.objects[1].dimensions)
    thickness = float(rest.extents.min())
    assert vertices.shape == rest.vertices.shape
    np.testing.assert_array_equal(result.poses[2], np.identity(4))  # frozen in world coordinates
    # trimesh's signed distance is positive inside the box: no vertex of the deformed film is
    depth = trimesh.proximity.signed_distance(box, vertices)
    assert depth.max() < PENETRATION_TOLERANCE_M, depth.max()
    # it lies on the box: the film over the box's top face rests within a few millimetres of it
    top = box.bounds[1, 2]
    over = (np.abs(vertices[:, 0] - box.centroid[0]) < 0.03) & (np.abs(vertices[:, 1] - box.centroid[1]) < 0.02)
    assert top < vertices[over, 2].min() < top + 0.006
    # a draped sheet, not the rest mesh moved: its edges hang lower than its middle
    assert np.ptp(vertices[:, 2]) > thickness + 0.01
    # its edges kept near their rest lengths (Blender's springs hold the film together; a few are
    # drawn out where the film bends over the box's edges): torn or exploded film would not
    edges = rest.edges_unique
    stretch = (np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
               / rest.edges_unique_length)
    low, high = np.percentile(stretch, [1, 99])
    assert 0.9 < low and high < 1.1 and 0.7 < stretch.min() and stretch.max() < 1.5, (stretch.min(), low, high,
                                                                                       stretch.max())


def test_a_rigid_part_dropped_after_the_pouch_lands_on_it(dropped):
    recipe, library, result = dropped
    part = posed(library, recipe.objects[2], result.poses[3])
    vertices = result.deformed[2]
    box = posed(library, recipe.objects[0], result.poses[1])
    # it rests on the film, not on the box through it: the padded pouch lies between them (its two
    # films' collision distances alone are 5 mm)
    assert part.bounds[0, 2] > box.bounds[1, 2] + 0.005
    # each point of its underside is above the film's top under it (the film's vertices within
    # 10 mm of it, about one of its 12-25 mm triangles), within 3 mm: Bullet's contact margin
    # (0.5 mm) and what the film's convex pieces bridge between vertices
    points = part.sample(2000, seed=0)
    underside = points[points[:, 2] < part.bounds[0, 2] + 0.002]
    checked = 0
    for point in underside:
        near = np.linalg.norm(vertices[:, :2] - point[:2], axis=1) < 0.010
        if near.any():
            checked += 1
            assert point[2] > vertices[near, 2].max() - 0.003, (point, vertices[near, 2].max())
    assert checked > 0.8 * len(underside) > 20, (checked, len(underside))
    # and it lies on it, within 4 mm
    near = np.linalg.norm(vertices[:, :2] - part.centroid[:2], axis=1) < 0.02
    assert part.bounds[0, 2] < vertices[near, 2].max() + 0.004


def test_the_pile_is_the_same_across_processes_with_the_same_seed():
    script = ("import sys, numpy as np; from pathlib import Path; sys.path.insert(0, sys.argv[1]);"
              "from tests.test_deformables_physics import drop;"
              "_, _, r = drop();"
              "sys.stdout.write(r.deformed[2].tobytes().hex() + ' ' + r.poses[3].tobytes().hex())")
    outputs = []
    for _ in range(2):
        done = subprocess.run([sys.executable, "-c", script, str(REPO)], capture_output=True,
                              text=True, check=True, cwd=REPO)
        outputs.append(done.stdout.strip().splitlines()[-1])
    assert outputs[0] == outputs[1]
    assert len(json.dumps(outputs[0])) > 1000  # the vertices themselves were compared


def test_a_deformable_wave_that_does_not_settle_is_dropped_again_then_reported_unsettled():
    from generator.backend import UnsettledScene
    from generator.blender import backend

    # 10 frames cannot settle a pouch falling 2 cm onto the floor (it lands after about 6 and drapes on)
    config = validate({**CONFIG, "physics": {"max_frames": 10, "redrops": 1}}, "unsettled pouch test")
    library = resolve(config)
    recipe = pouch_recipe(config, library)
    recipe = replace(recipe, objects=[replace(recipe.objects[1], wave=0)])
    with pytest.raises(UnsettledScene) as raised:
        backend.build_and_drop(recipe, config, library)
    assert raised.value.waves == [{"wave": 0, "objects": 1, "frames": 20, "settled": False, "redrops": 1,
                                   "substeps": config.physics.cloth_quality, "deformable": True}]


def test_the_second_pouch_of_a_wave_drapes_over_the_first_not_through_it():
    from generator.blender import backend

    config = validate(CONFIG, "two pouches test")
    library = resolve(config)
    recipe = pouch_recipe(config, library)
    box, first, _ = recipe.objects
    cx, cy = recipe.bin.centre_xy()
    # listed highest first: the lower one drapes first whatever the order
    second = replace(first, instance_id=3, spawn_offset=(cx - 0.005, cy + 0.01, 0.06))
    recipe = replace(recipe, objects=[box, second, first])
    _, result, _ = backend.build_and_drop(recipe, config, library)
    assert [(w.get("deformable", False), w["settled"]) for w in result.waves] == [(False, True), (True, True)]
    assert result.removed == [] and sorted(result.deformed) == [2, 3]
    lower = trimesh.Trimesh(result.deformed[2], library.mesh("pouch", first.dimensions).faces, process=False)
    upper = result.deformed[3]
    solid = posed(library, box, result.poses[1])
    for vertices in (result.deformed[2], upper):  # neither inside the box
        assert trimesh.proximity.signed_distance(solid, vertices).max() < PENETRATION_TOLERANCE_M

    def over_middle(v):
        return v[(np.abs(v[:, 0] - solid.centroid[0]) < 0.02) & (np.abs(v[:, 1] - solid.centroid[1]) < 0.015)]
    # the first lies on the box and the second on it: over the box's middle the upper pouch is higher
    assert np.median(over_middle(upper)[:, 2]) > np.median(over_middle(result.deformed[2])[:, 2]) + 0.003
    # and almost nowhere under it (a flattened pouch's inside is not defined where its films crossed,
    # so this looks up from each vertex rather than asking what is inside): measured 8 of 238, where
    # it hangs beside the box under the first one's overhang or pokes between its 12-25 mm triangles
    under = lower.ray.intersects_any(upper + [0.0, 0.0, 1e-4], np.tile([0.0, 0.0, 1.0], (len(upper), 1)))
    assert under.mean() < 0.05, under.sum()


def test_a_sheet_is_calm_on_its_vertices_mean_stray_not_its_worst():
    from generator.blender import cloth

    physics = validate({}, "calm test").physics
    frames = physics.settle_frames + 1
    seconds = (frames - 1) / physics.cloth_fps
    limit = physics.cloth_settle_speed * seconds  # 12.8 mm at the defaults
    rng = np.random.default_rng(0)
    rest = rng.uniform(-0.1, 0.1, (400, 3))
    # fluttering in place by up to 1 mm, and 5 of 400 vertices by 20 mm: calm
    flutter = rest + rng.uniform(-0.001, 0.001, (frames, 400, 3))
    flutter[:, :5] += rng.uniform(-0.02, 0.02, (frames, 5, 3))
    assert cloth.calm(flutter, physics)
    # the whole sheet sliding at 1.5x the calm speed: not calm
    t = np.arange(frames)[:, None, None] / physics.cloth_fps
    slide = rest + t * np.array([1.5 * physics.cloth_settle_speed, 0.0, 0.0])
    assert not cloth.calm(slide, physics)
    assert cloth.calm(rest + t * np.array([0.5 * physics.cloth_settle_speed, 0.0, 0.0]), physics)
    assert limit > 0.004


def test_a_frozen_sheets_convex_patches_cover_every_face_and_stay_local():
    from generator.blender import physics
    from generator.geometry import shapes

    rest = shapes.object_geometry("cloth", {"length_m": 0.35, "width_m": 0.3}).mesh
    # draped over a ridge along y: a tent whose flanks fall 45 degrees
    x, y = rest.vertices[:, 0], rest.vertices[:, 1]
    shape = np.column_stack([x * np.cos(np.pi / 4), y, 0.2 - np.abs(x) * np.sin(np.pi / 4)])
    patches = physics.sheet_patches(np.asarray(rest.vertices), shape, np.asarray(rest.faces))
    assert 20 <= len(patches) <= 60  # 5 cm cells over 35 x 30 cm
    hulls = [trimesh.convex.convex_hull(p) for p in patches]
    # every point of the draped surface is inside some piece (Bullet meets all of the film) ...
    surface = trimesh.Trimesh(shape, rest.faces, process=False).sample(3000, seed=1)
    inside = np.zeros(len(surface), bool)
    for hull in hulls:
        inside |= trimesh.proximity.signed_distance(hull, surface) > -1e-7
    assert inside.all(), (~inside).sum()
    # ... and each piece is local: no wider than about a cell, so it bridges a fold by little
    for points in patches:
        assert np.ptp(points[:, :2], axis=0).max() < 1.5 * physics.SHEET_PATCH_M
    # a flat patch is given the piece's thickness across its plane, not zero volume
    flat = physics.sheet_patches(np.asarray(rest.vertices), np.asarray(rest.vertices), np.asarray(rest.faces))
    assert all(np.isclose(np.ptp(p[:, 2]), physics.SHEET_PATCH_THICKNESS_M) for p in flat)
