"""Object templates: a YAML file per class in ``templates/objects/``.

A template names a shape builder (``generator.shapes``) with ranges for its dimensions, a
collision kind and a material distribution. Sampling a template gives one instance's concrete
dimensions and material; ``build_mesh`` turns those into the mesh. Later template kinds (YCB
meshes, user meshes) implement the same two steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
import trimesh
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from generator import shapes
from generator.config import ConfigError, FloatRange
from generator.paths import TEMPLATES_DIR


class MaterialDistribution(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    palette: list[tuple[float, float, float]] = Field(min_length=1)
    color_jitter: float = Field(0.05, ge=0, le=0.5)
    roughness: FloatRange = (0.4, 0.6)
    metallic: FloatRange = (0.0, 0.0)


class ObjectTemplate(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str
    category_id: int = Field(ge=1)
    supercategory: str = "object"
    shape: str
    collision: Literal["convex_hull", "convex_parts"]
    dimensions: dict[str, FloatRange]
    material: MaterialDistribution

    @model_validator(mode="after")
    def _dimensions_match_shape(self):
        if self.shape not in shapes.SHAPES:
            raise ValueError(f"unknown shape {self.shape!r} (known: {', '.join(sorted(shapes.SHAPES))})")
        wanted = set(shapes.shape_parameters(self.shape))
        if set(self.dimensions) != wanted:
            raise ValueError(f"shape {self.shape!r} needs dimensions {sorted(wanted)}, got {sorted(self.dimensions)}")
        if self.collision == "convex_parts" and self.shape not in shapes.COLLISION_PARTS:
            raise ValueError(f"shape {self.shape!r} has no convex collision parts; use collision: convex_hull")
        for key, (lo, _) in self.dimensions.items():
            if lo <= 0:
                raise ValueError(f"dimension {key} must be positive")
        return self


@dataclass(frozen=True)
class MaterialParams:
    base_color: tuple[float, float, float]
    roughness: float
    metallic: float


@lru_cache(maxsize=None)
def load_template(name: str) -> ObjectTemplate:
    path = TEMPLATES_DIR / "objects" / f"{name}.yaml"
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: template not found") from None
    except yaml.YAMLError:
        raise ConfigError(f"{path}: invalid YAML") from None
    try:
        template = ObjectTemplate.model_validate(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(p) for p in first["loc"]) or "(top level)"
        raise ConfigError(f"{path}: {loc}: {first['msg']}") from None
    if template.name != name:
        raise ConfigError(f"{path}: name {template.name!r} does not match the file name")
    return template


def all_templates() -> list[ObjectTemplate]:
    """Every object template shipped, sorted by category id (ids must be unique)."""
    found = [load_template(p.stem) for p in sorted((TEMPLATES_DIR / "objects").glob("*.yaml"))]
    found.sort(key=lambda t: t.category_id)
    ids = [t.category_id for t in found]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{TEMPLATES_DIR / 'objects'}: duplicate category_id among templates")
    return found


def sample_dimensions(template: ObjectTemplate, rng: np.random.Generator) -> dict[str, float]:
    return {key: float(rng.uniform(lo, hi)) for key, (lo, hi) in sorted(template.dimensions.items())}


def sample_material(template: ObjectTemplate, rng: np.random.Generator) -> MaterialParams:
    dist = template.material
    base = np.asarray(dist.palette[int(rng.integers(len(dist.palette)))])
    color = np.clip(base + rng.uniform(-dist.color_jitter, dist.color_jitter, 3), 0.0, 1.0)
    return MaterialParams(
        base_color=tuple(round(float(c), 6) for c in color),
        roughness=round(float(rng.uniform(*dist.roughness)), 6),
        metallic=round(float(rng.uniform(*dist.metallic)), 6),
    )


def build_mesh(template_name: str, dimensions: dict[str, float]) -> trimesh.Trimesh:
    return shapes.object_mesh(load_template(template_name).shape, dimensions)


def build_keypoints(template_name: str, dimensions: dict[str, float]) -> tuple[list[str], np.ndarray]:
    return shapes.object_keypoints(load_template(template_name).shape, dimensions)


def build_superquadrics(template_name: str, dimensions: dict[str, float]) -> list:
    """The instance's superquadric parts in its object frame."""
    from generator.labels.superquadrics import Superquadric

    parts = shapes.object_superquadric_parts(load_template(template_name).shape, dimensions)
    return [Superquadric(e1, e2, tuple(scale), np.eye(3), np.asarray(centre)) for e1, e2, scale, centre in parts]


def nominal_dimensions(template: ObjectTemplate) -> dict[str, float]:
    return {k: (lo + hi) / 2 for k, (lo, hi) in sorted(template.dimensions.items())}


@lru_cache(maxsize=None)
def superquadric_schema(template_name: str) -> dict:
    """COCO category fields: canonical parts of the nominal instance and how well they fit its mesh."""
    from generator.labels.superquadrics import canonical, fit_quality

    template = load_template(template_name)
    dims = nominal_dimensions(template)
    parts = build_superquadrics(template.name, dims)
    return {"superquadrics": [canonical(p).to_record() for p in parts],
            "superquadric_fit": fit_quality(build_mesh(template.name, dims), parts)}


def keypoint_schema(template: ObjectTemplate) -> dict:
    """COCO category fields: keypoint names, 1-based skeleton, symmetries as permutations."""
    names, _ = shapes.object_keypoints(template.shape, {k: lo for k, (lo, _) in template.dimensions.items()})
    return {
        "keypoints": names,
        "skeleton": [[names.index(a) + 1, names.index(b) + 1] for a, b in shapes.keypoint_skeleton(template.shape, names)],
        "symmetries": shapes.keypoint_symmetries(template.shape, names),
    }


def build_collision_parts(template_name: str, dimensions: dict[str, float]) -> list[trimesh.Trimesh]:
    """Convex collision pieces in the object frame; empty when the whole mesh's hull is used."""
    template = load_template(template_name)
    if template.collision != "convex_parts":
        return []
    _, parts = shapes.object_geometry(template.shape, dimensions)
    return [trimesh.convex.convex_hull(points) for points in parts]
