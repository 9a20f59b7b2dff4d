"""SceneRecipe: everything the seed decides, sampled before Blender builds anything.

Scene ``i`` of a dataset draws only from ``numpy.random.default_rng([seed, i])``, so its
content never depends on which other scenes are generated, or in which process. Each part has a
module of its own: the bin (bin_params), materials (finishes), lights (lighting), viewpoints
(views), distractors, waves and spawn places (waves) and difficulty steering (difficulty); here the
objects, and the order in which the parts draw.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from generator.config import MAX_OBJECTS, Config
from generator.errors import ConfigError
from generator.io.jsonfile import rounded
from generator.library import Library
from generator.library.templates import ObjectTemplate
from generator.recipe.bin_params import BinParams, configured_bin
from generator.recipe.difficulty import choose_classes, spawn_gap, target_level
from generator.recipe.distractors import Distractor, sample_distractors
from generator.recipe.finishes import MaterialParams, sample_finish, sample_material, sample_surfaces, sample_table_color
from generator.recipe.lighting import Lighting, sample_lighting, sample_studio
from generator.recipe.views import View, rig_views, sample_view
from generator.recipe.waves import (fill_column, fill_volume, fill_waves, random_quaternion, separate_deformables,
                                    sheet_quaternion, spawn_box, split_waves, wave_offsets)

APPEARANCE_STREAM = 7  # finishes, surfaces and lights draw from rng([seed, scene, 7]): poses never depend on them


@dataclass(frozen=True)
class ObjectInstance:
    instance_id: int  # >= 1; 0 is "no object" in the instance map
    template: str
    category_id: int
    collision: str
    dimensions: dict[str, float]
    material: MaterialParams
    wave: int  # a wave is all rigid or all deformable
    # Spawn position: x, y in world; z above the wave's spawn base (rim or pile top, known only
    # after the previous wave has settled). Rotation as a unit quaternion (w, x, y, z).
    spawn_offset: tuple[float, float, float]
    spawn_quaternion: tuple[float, float, float, float]


@dataclass(frozen=True)
class SceneRecipe:
    scene_id: int
    seed: int
    target_difficulty: int | None
    bin: BinParams
    table_color: tuple[float, float, float]
    objects: list[ObjectInstance]
    lighting: Lighting
    views: list[View] = field(default_factory=list)
    # What a wave's spawn offsets are above: "rim" (the rim, or the pile top once it is higher) or
    # "pile" (the floor, or the pile top): fill drops each wave into the free space above the pile.
    spawn_base: str = "rim"
    distractors: list[Distractor] = field(default_factory=list)  # render.distractors

    def to_dict(self) -> dict:
        data = asdict(self)
        del data["bin"]["authored_scene"]
        if not self.distractors:  # without distractors, scene records stay as they were
            del data["distractors"]
        for view, view_data in zip(self.views, data["views"]):
            view_data["T_world_from_cam"] = rounded(view.T_world_from_cam)
            view_data["K"] = rounded(view.intrinsics.K)
        return data


def sample_dimensions(template: ObjectTemplate, rng: np.random.Generator) -> dict[str, float]:
    ranges = template.dimensions if template.shape is not None else {"scale": template.scale_range()}
    return {key: float(rng.uniform(lo, hi)) for key, (lo, hi) in sorted(ranges.items())}


def _spawn_rotation(library: Library, name: str, dimensions: dict, rng: np.random.Generator) -> tuple:
    """A uniform random rotation; a deformable's lays it roughly flat (``sheet_quaternion``)."""
    if not library.is_deformable(name):
        return random_quaternion(rng)
    return sheet_quaternion(int(np.argmin(library.geometry(name, dimensions).mesh.extents)), rng)


def _draft(library: Library, template: ObjectTemplate, rng: np.random.Generator) -> tuple:
    """(template, dimensions, material, spawn rotation) of one object."""
    dims = {k: round(v, 9) for k, v in sample_dimensions(template, rng).items()}
    return template, dims, sample_material(template, rng), _spawn_rotation(library, template.name, dims, rng)


def _fill_drafts(config: Config, library: Library, bin_params: BinParams, rng: np.random.Generator) -> tuple[list, list]:
    """Objects drawn one by one until their volume (``fill_volume``: convex hulls, a bag's rest
    volume, a cloth's layer) reaches the fill share of the bin's inner volume; and their planned waves."""
    names = sorted(n for n, w in config.objects.classes.items() if w > 0)
    weights = np.array([config.objects.classes[n] for n in names], dtype=float)
    inner = bin_params.inner_volume()
    target = config.objects.fill * inner
    drafts, hulls = [], []
    while sum(hulls) < target:
        if len(drafts) == MAX_OBJECTS:
            raise ConfigError(f"objects.fill: {config.objects.fill} of this bin takes more than {MAX_OBJECTS} objects "
                              f"of these classes (the most a scene can hold): lower fill or use larger classes")
        draft = _draft(library, library.template(names[int(rng.choice(len(names), p=weights / weights.sum()))]), rng)
        drafts.append(draft)
        hulls.append(fill_volume(library, draft[0].name, draft[1]))
    box_volumes = []
    for template, dims, _, quaternion in drafts:
        lo, hi = spawn_box(library, template.name, dims, quaternion)
        box_volumes.append(float(np.prod(hi - lo)))
    return drafts, fill_waves(hulls, box_volumes, inner, fill_column(bin_params))


def redrop_spawn(config: Config, library: Library, recipe: SceneRecipe, wave: int,
                 attempt: int) -> dict[int, tuple[tuple[float, float, float], tuple[float, float, float, float]]]:
    """New spawn offsets and rotations for a wave that did not settle (attempt 1, 2, ...), drawn
    only from ``default_rng([seed, scene_id, 1000 + attempt, wave])``: the same in every process.
    Returns instance_id -> (offset, quaternion)."""
    rng = np.random.default_rng([recipe.seed, recipe.scene_id, 1000 + attempt, wave])
    members = [i for i in recipe.objects if i.wave == wave]
    quaternions = [tuple(round(float(c), 9) for c in _spawn_rotation(library, i.template, i.dimensions, rng))
                   for i in members]
    offsets = wave_offsets(recipe.bin, [spawn_box(library, i.template, i.dimensions, q)
                                        for i, q in zip(members, quaternions)],
                           spawn_gap(config, recipe.target_difficulty), recipe.spawn_base == "pile", rng)
    return {i.instance_id: (o, q) for i, o, q in zip(members, offsets, quaternions)}


def sample_scene_recipe(config: Config, library: Library, scene_id: int) -> SceneRecipe:
    rng = np.random.default_rng([config.dataset.seed, scene_id])
    bin_params = configured_bin(config, library)

    mix = config.objects.difficulty_mix
    target = target_level(mix, scene_id) if mix else None
    gap = spawn_gap(config, target)
    if config.objects.fill is None:
        drafts = [_draft(library, library.template(name), rng) for name in choose_classes(config, rng, target)]
        waves = split_waves(len(drafts), config.objects.waves)
    else:
        drafts, waves = _fill_drafts(config, library, bin_params, rng)
    waves = separate_deformables(waves, [t.kind == "deformable" for t, _, _, _ in drafts])
    count = len(drafts)
    boxes = [spawn_box(library, t.name, d, q) for t, d, _, q in drafts]

    offsets: list = [None] * count
    for wave in sorted(set(waves)):
        members = [i for i in range(count) if waves[i] == wave]
        for i, offset in zip(members, wave_offsets(bin_params, [boxes[i] for i in members], gap,
                                                   config.objects.fill is not None, rng)):
            offsets[i] = offset

    objects = [
        ObjectInstance(
            instance_id=i + 1, template=t.name, category_id=t.category_id, collision=t.collision,
            dimensions=d, material=m, wave=waves[i], spawn_offset=offsets[i],
            spawn_quaternion=tuple(round(float(c), 9) for c in q),
        )
        for i, (t, d, m, q) in enumerate(drafts)
    ]
    studio = sample_studio(config.lighting, rng)
    table_color = sample_table_color(rng)

    appearance = np.random.default_rng([config.dataset.seed, scene_id, APPEARANCE_STREAM])
    objects = [replace(o, material=sample_finish(o.material, library.template(o.template).material.family, appearance))
               for o in objects]
    bin_params = replace(bin_params, **sample_surfaces(config, table_color, appearance))
    lighting = sample_lighting(config, studio, bin_params, appearance)

    authored = bin_params.authored_scene
    if authored is not None and authored.cameras:  # the authored camera rig replaces the sampled viewpoints
        views = rig_views(config, authored)
    else:
        views = [sample_view(config, bin_params, rng, view_id) for view_id in range(config.dataset.views_per_scene)]
    distractors = sample_distractors(config, bin_params, views, appearance)  # the appearance stream's last draws
    return SceneRecipe(scene_id, config.dataset.seed, target, bin_params, table_color, objects, lighting, views,
                       spawn_base="rim" if config.objects.fill is None else "pile", distractors=distractors)
