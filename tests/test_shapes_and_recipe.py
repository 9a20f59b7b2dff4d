"""Templates, procedural meshes and scene recipes (pure numpy, no Blender)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from generator.geometry import bins
from generator.config import Config, validate
from generator.library import resolve
from generator.recipe import sample_dimensions, sample_scene_recipe

pytestmark = pytest.mark.pure  # no Blender: the same on both wheels, run on one (Makefile)

SHIPPED = resolve(Config())


def recipe_of(config, scene_id: int):
    return sample_scene_recipe(config, resolve(config), scene_id)


# deformables are sheets centred on their area (tests/test_deformable_shapes.py)
@pytest.mark.parametrize("template", [t for t in SHIPPED.templates.values() if t.kind == "rigid"], ids=lambda t: t.name)
def test_template_meshes_are_closed_centred_and_sized(template):
    rng = np.random.default_rng(3)
    for _ in range(5):
        dims = sample_dimensions(template, rng)
        mesh = SHIPPED.mesh(template.name, dims)
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
        # origin at the centre of mass (an independent estimate: trimesh's own mass properties)
        assert np.linalg.norm(mesh.center_mass) < 1e-6
        extent = mesh.extents.max()
        assert 0.02 < extent < 0.4  # realistic household object sizes (the YCB hammer is 0.33 m), metres
        for part in SHIPPED.collision_parts(template.name, dims):
            assert part.is_convex
            # no convex piece sticks out of the visual mesh by more than 3 mm (or the object would
            # hover); hand-made procedural pieces also hug the surface from inside
            signed = trimesh.proximity.signed_distance(mesh, part.vertices)  # > 0 inside
            assert (-signed).max() < 3e-3
            if template.shape is not None:
                assert np.abs(signed).max() < 3e-3


def test_at_least_ten_procedural_classes():
    assert len([t for t in SHIPPED.templates.values() if t.shape is not None]) >= 10


def test_bin_is_a_closed_container_with_the_requested_footprint():
    length, width, height, wall, floor, draft = 0.6, 0.4, 0.175, 0.006, 0.006, 2.0
    mesh = bins.bin_mesh(length, width, height, wall, floor, draft, 0.03)
    assert mesh.is_watertight and mesh.is_volume
    assert np.allclose(mesh.bounds, [[-length / 2, -width / 2, 0], [length / 2, width / 2, height]])
    hx, hy = bins.bin_inner_floor_half_extents(length, width, height, wall, floor, draft)
    # a ray straight down inside the floor footprint hits the floor top first
    hits, _, _ = mesh.ray.intersects_location([[0.9 * hx, 0.5 * hy, 1.0]], [[0, 0, -1]])
    assert np.isclose(hits[:, 2].max(), floor)
    # just outside the inner floor, the ray hits the drafted inner wall above the floor
    hits, _, _ = mesh.ray.intersects_location([[hx + 0.002, 0.0, 1.0]], [[0, 0, -1]])
    assert hits[:, 2].max() > floor + 1e-3


def test_recipe_is_deterministic_and_independent_of_scene_count():
    few = validate({"dataset": {"scenes": 2, "seed": 11}}, "inline")
    many = validate({"dataset": {"scenes": 50, "seed": 11}}, "inline")
    a, b = recipe_of(few, 1).to_dict(), recipe_of(many, 1).to_dict()
    assert a == b
    assert recipe_of(few, 0).to_dict() != a
    other_seed = validate({"dataset": {"scenes": 2, "seed": 12}}, "inline")
    assert recipe_of(other_seed, 1).to_dict() != a


def test_spawn_poses_do_not_interpenetrate_and_count_follows_config():
    config = validate({"objects": {"count": [20, 20], "waves": 2}}, "inline")
    recipe = recipe_of(config, 0)
    assert len(recipe.objects) == 20
    assert {o.wave for o in recipe.objects} == {0, 1}
    for wave in (0, 1):
        members = [o for o in recipe.objects if o.wave == wave]
        meshes = []
        for o in members:
            m = SHIPPED.mesh(o.template, o.dimensions)
            m.apply_transform(trimesh.transformations.quaternion_matrix(o.spawn_quaternion))
            m.apply_translation(o.spawn_offset)
            meshes.append(m)
        for i in range(len(meshes)):
            for j in range(i + 1, len(meshes)):
                inside = meshes[j].contains(meshes[i].vertices)
                assert not inside.any(), (members[i].instance_id, members[j].instance_id)


def test_views_look_at_the_bin_from_the_configured_cap():
    config = validate({"dataset": {"views_per_scene": 8}, "camera": {"elevation_deg": [60, 80],
                                                                       "distance_m": [1.0, 1.2]}}, "inline")
    for view in recipe_of(config, 0).views:
        T = view.T_world_from_cam
        position, forward = T[:3, 3], T[:3, 2]
        assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
        assert np.isclose(np.linalg.det(T[:3, :3]), 1.0)
        to_bin = -position / np.linalg.norm(position)
        assert forward @ to_bin > 0.99
        elevation = np.degrees(np.arcsin((position[2] - 0.05) / np.linalg.norm(position - [0, 0, 0.05])))
        assert 57 < elevation < 83
        assert 0.95 < np.linalg.norm(position - [0, 0, 0.05]) < 1.25


def test_difficulty_mix_schedules_levels_and_steers_counts_and_duplicates():
    from generator.recipe import target_level

    mix = {1: 1, 2: 1, 3: 1, 4: 1, 5: 1}
    first_ten = [target_level(mix, i) for i in range(10)]
    assert sorted(first_ten) == [1, 1, 2, 2, 3, 3, 4, 4, 5, 5]
    assert [target_level({2: 3, 5: 1}, i) for i in range(8)].count(2) == 6
    config = validate({"dataset": {"scenes": 10}, "objects": {"difficulty_mix": mix}}, "inline")
    for scene_id in range(10):
        recipe = recipe_of(config, scene_id)
        classes = [o.template for o in recipe.objects]
        assert recipe.target_difficulty == first_ten[scene_id]
        if recipe.target_difficulty == 1:
            assert len(classes) <= 2 and len(set(classes)) == len(classes)
        elif recipe.target_difficulty in (2, 3):
            assert len(set(classes)) == len(classes)
        else:
            assert len(set(classes)) < len(classes)
    with pytest.raises(Exception, match="difficulty levels 1 to 5"):
        validate({"objects": {"difficulty_mix": {6: 1.0}}}, "inline")


def test_an_authored_bin_holds_what_lies_above_its_floor_and_walls_not_what_lies_on_its_rim_or_beside_it():
    """AuthoredScene.holds against the tray's known dimensions: a centre of mass resting against a
    wall inside is in the bin, though it is outside the 80% footprint that spawning uses."""
    from generator.library.authored_scene import AuthoredScene

    length, width, height, wall, floor = 0.36, 0.3, 0.12, 0.006, 0.008
    tray = bins.bin_mesh(length, width, height, wall, floor, 0.0, 0.02)
    tray.apply_translation((0.4, -0.1, 0.0))
    template = AuthoredScene(None, np.asarray(tray.vertices), np.asarray(tray.faces), None, [], False)
    inner_x = length / 2 - wall
    assert template.spawn_half_extents()[0] < inner_x - 0.01  # spawning keeps off the walls
    assert template.holds((0.4, -0.1, floor + 0.03))
    assert template.holds((0.4 + inner_x - 0.004, -0.1, floor + 0.02))  # against the +x wall, inside
    assert template.holds((0.4, -0.1 - (width / 2 - wall) + 0.004, height + 0.05))  # piled above the rim, over the floor
    assert not template.holds((0.4 + length / 2 - wall / 2, -0.1, height + 0.01))  # lying on the rim
    assert not template.holds((0.4 + length / 2 + 0.05, -0.1, 0.02))  # beside the bin, on the table
    assert template.footprint_half_extents() == pytest.approx((length / 2, width / 2))
