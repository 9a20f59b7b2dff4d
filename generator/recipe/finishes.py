"""Materials: an object's colour, gloss and pattern from its template, its family's finish, the bin's
and the table's surfaces, and the random textures of domain randomisation."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from generator.config import Config
from generator.library.templates import ObjectTemplate
from generator.materials import FAMILIES
from generator.recipe.rounding import round6
from generator.schema import Vector3


@dataclass(frozen=True)
class MaterialParams:
    base_color: Vector3
    roughness: float
    metallic: float
    pattern: str = "plain"
    pattern_color: Vector3 = (0.9, 0.9, 0.9)
    pattern_scale: float = 10.0
    pattern_seed: float = 0.0  # offsets the procedural texture, so two instances differ
    # the family's finish (generator.materials.FAMILIES), drawn per instance from the scene's appearance stream
    family: str = "plastic"
    ior: float = 1.5
    specular: float = 0.5  # Principled "Specular IOR Level" (0.5: the IOR's own reflectance)
    coat: float = 0.0
    anisotropic: float = 0.0
    anisotropic_rotation: float = 0.0
    sheen: float = 0.0
    subsurface: float = 0.0
    subsurface_scale_m: float = 0.0
    transmission: float = 0.0


def sample_finish(material: MaterialParams, family: str, rng: np.random.Generator) -> MaterialParams:
    """The material with its family's finish drawn (in the finish's key order, the same in every process)."""
    drawn = {key: round6(rng.uniform(lo, hi)) for key, (lo, hi) in FAMILIES[family].finish.items()}
    return replace(material, family=family, **drawn)


def sample_material(template: ObjectTemplate, rng: np.random.Generator) -> MaterialParams:
    dist = template.material

    def pick(palette):
        base = np.asarray(palette[int(rng.integers(len(palette)))])
        return tuple(round6(c) for c in np.clip(base + rng.uniform(-dist.color_jitter, dist.color_jitter, 3), 0, 1))

    base_color = pick(dist.palette)
    roughness = round6(rng.uniform(*dist.roughness))
    metallic = round6(rng.uniform(*dist.metallic))
    if dist.pattern == "plain":
        return MaterialParams(base_color, roughness, metallic)
    return MaterialParams(base_color, roughness, metallic, dist.pattern, pick(dist.pattern_palette),
                          round6(rng.uniform(*dist.pattern_scale)), round6(rng.uniform(0, 100)))


def sample_table_color(rng: np.random.Generator) -> tuple[float, float, float]:
    """A grey table, slightly tinted."""
    grey = float(rng.uniform(0.15, 0.45))
    return tuple(round6(grey * float(c)) for c in rng.uniform(0.9, 1.05, 3))


RANDOM_TEXTURES = ("mottled", "stripes", "speckled", "checker", "voronoi", "wave")  # render.random_textures


def sample_surfaces(config: Config, table_color: Vector3, rng: np.random.Generator) -> dict[str, MaterialParams]:
    """Bin and table surfaces of a scene: moulded polypropylene around the configured colour (a
    little lighter or darker, glossier or more matte, as mouldings and wear vary) and a table whose
    finish ranges from painted steel to worn laminate; with ``render.random_textures`` both get a
    random two-colour procedural texture instead (domain randomisation)."""
    colour = np.asarray(config.bin.color)
    surfaces = {
        "surface": MaterialParams(
            tuple(round6(c) for c in np.clip(colour * rng.uniform(0.85, 1.15) + rng.uniform(-0.02, 0.02, 3), 0, 1)),
            round6(np.clip(config.bin.roughness + rng.uniform(-0.1, 0.1), 0.2, 0.8)), 0.0,
            family="plastic", ior=round6(rng.uniform(1.46, 1.5))),
        "table_surface": MaterialParams(table_color, round6(rng.uniform(0.35, 0.9)), 0.0,
                                        pattern="mottled", pattern_color=table_color,
                                        pattern_scale=round6(rng.uniform(1.5, 4.0)),
                                        pattern_seed=round6(rng.uniform(0, 100)), family="plastic"),
    }
    if config.render.random_textures:
        for key, surface in surfaces.items():
            surfaces[key] = random_texture(surface, rng)
    return surfaces


def random_texture(surface: MaterialParams, rng: np.random.Generator) -> MaterialParams:
    colours = rng.uniform(0.02, 0.9, (2, 3))
    return replace(surface, base_color=tuple(round6(c) for c in colours[0]),
                   pattern=RANDOM_TEXTURES[int(rng.integers(len(RANDOM_TEXTURES)))],
                   pattern_color=tuple(round6(c) for c in colours[1]),
                   pattern_scale=round6(rng.uniform(2.0, 60.0)),
                   pattern_seed=round6(rng.uniform(0, 100)))
