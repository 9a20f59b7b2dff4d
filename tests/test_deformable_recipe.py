"""Scene recipes with deformables (pure numpy, no Blender): their own waves, interleaved with the
rigid ones; sheets spawn lying roughly flat; the fill counts their volume; the same seed gives the
same recipe in another process."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from generator.config import validate
from generator.library import resolve
from generator.recipe import sample_scene_recipe
from tests.conftest import REPO

pytestmark = pytest.mark.pure  # no Blender: the same on both wheels, run on one (Makefile)

MIXED = {"objects": {"count": [10, 14], "waves": 3, "classes": {"box": 1, "can": 1, "polybag": 1, "pouch": 1, "cloth": 1}}}


def test_deformables_drop_in_waves_of_their_own_and_a_rigid_wave_lands_on_them():
    config = validate(MIXED, "test")
    library = resolve(config)
    seen_rigid_after_bags = 0
    for scene_id in range(12):
        recipe = sample_scene_recipe(config, library, scene_id)
        kinds = {}
        for o in recipe.objects:
            kinds.setdefault(o.wave, set()).add(library.template(o.template).kind)
        assert all(len(k) == 1 for k in kinds.values())  # never a mixed wave
        assert sorted(kinds) == list(range(len(kinds)))  # numbered without gaps
        order = [kinds[w].pop() for w in sorted(kinds)]
        if "deformable" in order and order.count("rigid") >= 2:
            # three planned waves: some bags drape over the first rigid wave and another rigid wave follows
            assert order[-1] == "rigid"
            seen_rigid_after_bags += 1
    assert seen_rigid_after_bags >= 6


def test_sheets_spawn_lying_roughly_flat_with_any_yaw():
    config = validate(MIXED, "test")
    library = resolve(config)
    tilts, yaws = [], []
    for scene_id in range(12):
        for o in sample_scene_recipe(config, library, scene_id).objects:
            if not library.is_deformable(o.template):
                continue
            w, x, y, z = o.spawn_quaternion
            rotation = Rotation.from_quat([x, y, z, w])
            rest = library.mesh(o.template, o.dimensions)
            thin = np.eye(3)[int(np.argmin(rest.extents))]  # the sheet's normal at rest
            normal = rotation.apply(thin)
            tilts.append(np.degrees(np.arccos(abs(normal[2]))))
            long_axis = rotation.apply(np.eye(3)[int(np.argmax(rest.extents))])
            yaws.append(np.degrees(np.arctan2(long_axis[1], long_axis[0])) % 180)
    assert len(tilts) > 20 and max(tilts) <= 15.0 + 1e-6 and np.mean(tilts) > 3.0
    assert np.histogram(yaws, bins=3, range=(0, 180))[0].min() > 0  # every direction occurs


def _triangle_areas(mesh) -> float:
    a, b, c = (mesh.vertices[mesh.faces[:, k]] for k in range(3))
    return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())


def test_the_fill_counts_a_cloths_layer_and_a_bags_rest_volume():
    config = validate({"objects": {"fill": 0.1, "classes": {"cloth": 1, "polybag": 1}}}, "test")
    library = resolve(config)
    recipe = sample_scene_recipe(config, library, 0)
    target = 0.1 * recipe.bin.inner_volume()

    def volume(o):  # independent: signed tetrahedra for the closed bag, triangle areas for the cloth
        mesh = library.mesh(o.template, o.dimensions)
        if o.template == "cloth":
            return _triangle_areas(mesh) * 0.004
        v = mesh.vertices[mesh.faces]
        return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6)

    volumes = [volume(o) for o in recipe.objects]
    assert {o.template for o in recipe.objects} == {"cloth", "polybag"}
    assert sum(volumes) >= target > sum(volumes[:-1])  # drawn until the fill is reached, not beyond


RECIPE = """
import json, sys
from generator.config import validate
from generator.library import resolve
from generator.recipe import sample_scene_recipe
config = validate(json.loads(sys.argv[1]), "test")
print(json.dumps(sample_scene_recipe(config, resolve(config), 3).to_dict(), sort_keys=True))
"""


def test_the_same_seed_gives_the_same_recipe_in_another_process():
    config = validate(MIXED, "test")
    here = json.dumps(sample_scene_recipe(config, resolve(config), 3).to_dict(), sort_keys=True)
    result = subprocess.run([sys.executable, "-c", RECIPE, json.dumps(MIXED)], cwd=REPO, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip() == here


def test_the_logistics_preset_samples_cartons_bags_and_pouches_in_alternating_waves():
    from generator.config import load_config

    path = REPO / "render_configs" / "logistics.yaml"
    config = load_config(path)
    library = resolve(config, str(path))
    found = set()
    for scene_id in range(config.dataset.scenes):
        recipe = sample_scene_recipe(config, library, scene_id)
        kinds = [library.template(o.template).kind for o in sorted(recipe.objects, key=lambda o: o.wave)]
        assert "deformable" in kinds and kinds[0] == kinds[-1] == "rigid"  # bags between rigid waves
        found |= {o.template for o in recipe.objects}
    assert {"polybag", "pouch", "carton"} <= found
