"""SceneRecipe: everything the seed decides, sampled before Blender builds anything.

Scene ``i`` of a dataset draws only from ``numpy.random.default_rng([seed, i])``, so its
content never depends on which other scenes are generated, or in which process.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import trimesh

from generator.geometry import bins, shapes
from generator.errors import ConfigError
from generator.schema import Vector3
from generator.geometry.camera import Intrinsics, intrinsics_from_config, look_at, spherical_cap_position
from generator.config import MAX_OBJECTS, Config
from generator.library import Library
from generator.io.jsonfile import rounded
from generator.library.authored_scene import AuthoredScene
from generator.library.templates import ObjectTemplate


@dataclass(frozen=True)
class BinParams:
    outer_length_m: float
    outer_width_m: float
    height_m: float
    wall_thickness_m: float
    floor_thickness_m: float
    draft_angle_deg: float
    corner_radius_m: float
    color: tuple[float, float, float]
    roughness: float
    template_blend: str | None = None  # an authored scene (generator.library.authored_scene) replaces the procedural bin
    klt: str | None = None  # a VDA KLT (generator.geometry.bins.klt_mesh) of the size above, in place of the plain container
    # the scene's bin and table surfaces, drawn with the finishes (sample_surfaces)
    surface: MaterialParams | None = None
    table_surface: MaterialParams | None = None
    # that scene's description, from the library (not part of the recipe's record: the path is)
    authored_scene: AuthoredScene | None = field(default=None, compare=False, repr=False)

    def mesh(self):
        if self.template_blend:
            return self.authored_scene.bin_mesh()
        build = bins.klt_mesh if self.klt else bins.bin_mesh
        return build(self.outer_length_m, self.outer_width_m, self.height_m, self.wall_thickness_m,
                     self.floor_thickness_m, self.draft_angle_deg, self.corner_radius_m)

    def _wall_footprint(self) -> tuple[float, float]:
        """Outer length and width of the wall's top edge (inside a KLT's stacking rim)."""
        if self.klt:
            return bins.klt_shell_footprint(self.outer_length_m, self.outer_width_m, self.corner_radius_m)[:2]
        return self.outer_length_m, self.outer_width_m

    def centre_xy(self) -> tuple[float, float]:
        return self.authored_scene.centre_xy() if self.template_blend else (0.0, 0.0)

    def rim_z(self) -> float:
        return self.authored_scene.rim_z() if self.template_blend else self.height_m

    def floor_z(self) -> float:
        """Height of the inner floor's top."""
        return self.authored_scene.floor_z() if self.template_blend else self.floor_thickness_m

    def inner_rim_half_extents(self) -> tuple[float, float]:
        """Half extents (x, y) of the opening at the rim, around centre_xy: what counts as inside the bin
        (an authored bin's whole footprint: its own shape decides, ``AuthoredScene.holds``)."""
        if self.template_blend:
            return self.authored_scene.footprint_half_extents()
        length, width = self._wall_footprint()
        return length / 2 - self.wall_thickness_m, width / 2 - self.wall_thickness_m

    def inner_volume(self) -> float:
        """Volume of the cavity up to the rim (m^3): the bin's convex hull less its material."""
        mesh = self.mesh()
        return float(mesh.convex_hull.volume - mesh.volume)

    def inner_floor_half_extents(self) -> tuple[float, float]:
        """Half extents (x, y) of the floor (around centre_xy) that objects are spawned over."""
        if self.template_blend:
            return self.authored_scene.spawn_half_extents()
        return bins.bin_inner_floor_half_extents(*self._wall_footprint(), self.height_m,
                                                   self.wall_thickness_m, self.floor_thickness_m, self.draft_angle_deg)


@dataclass(frozen=True)
class MaterialParams:
    base_color: Vector3
    roughness: float
    metallic: float
    pattern: str = "plain"
    pattern_color: Vector3 = (0.9, 0.9, 0.9)
    pattern_scale: float = 10.0
    pattern_seed: float = 0.0  # offsets the procedural texture, so two instances differ
    # the family's finish (FINISHES), drawn per instance from the scene's appearance stream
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


# Per family, ranges of the finish in physical terms (IOR of the material, gloss of its coating);
# colour, roughness and metallic come from the template. Moulded PP/ABS ~1.46-1.5, PET 1.57, soda-lime
# glass 1.52; fruit skin scatters light a few millimetres under a waxy coat; tinplate is bare metal.
FINISHES = {
    "plastic": {"ior": (1.46, 1.52), "specular": (0.45, 0.55)},
    "cardboard": {"ior": (1.45, 1.55), "specular": (0.25, 0.45), "coat": (0.0, 0.25), "sheen": (0.0, 0.15)},
    "metal": {"ior": (1.5, 1.5), "specular": (0.5, 0.5), "coat": (0.0, 0.3)},
    "brushed_metal": {"ior": (1.5, 1.5), "specular": (0.5, 0.5), "anisotropic": (0.5, 0.9),
                      "anisotropic_rotation": (0.0, 1.0)},
    "rubber": {"ior": (1.5, 1.53), "specular": (0.2, 0.35), "sheen": (0.1, 0.3)},
    "fruit": {"ior": (1.38, 1.45), "specular": (0.4, 0.6), "coat": (0.05, 0.3), "subsurface": (0.1, 0.3),
              "subsurface_scale_m": (0.002, 0.006)},
    "wood": {"ior": (1.5, 1.55), "specular": (0.3, 0.45), "coat": (0.0, 0.2)},
    "clear_plastic": {"ior": (1.49, 1.58), "specular": (0.5, 0.5), "transmission": (0.95, 1.0)},
    "glass": {"ior": (1.5, 1.52), "specular": (0.5, 0.5), "transmission": (1.0, 1.0)},
}
APPEARANCE_STREAM = 7  # finishes, surfaces and lights draw from rng([seed, scene, 7]): poses never depend on them


def sample_finish(material: MaterialParams, family: str, rng: np.random.Generator) -> MaterialParams:
    """The material with its family's finish drawn (in FINISHES' key order, the same in every process)."""
    ranges = FINISHES[family]
    drawn = {key: round(float(rng.uniform(lo, hi)), 6) for key, (lo, hi) in ranges.items()}
    return replace(material, family=family, **drawn)


def sample_dimensions(template: ObjectTemplate, rng: np.random.Generator) -> dict[str, float]:
    ranges = template.dimensions if template.shape is not None else {"scale": template.scale_range()}
    return {key: float(rng.uniform(lo, hi)) for key, (lo, hi) in sorted(ranges.items())}


def sample_material(template: ObjectTemplate, rng: np.random.Generator) -> MaterialParams:
    dist = template.material

    def pick(palette):
        base = np.asarray(palette[int(rng.integers(len(palette)))])
        return tuple(round(float(c), 6) for c in np.clip(base + rng.uniform(-dist.color_jitter, dist.color_jitter, 3), 0, 1))

    base_color = pick(dist.palette)
    roughness = round(float(rng.uniform(*dist.roughness)), 6)
    metallic = round(float(rng.uniform(*dist.metallic)), 6)
    if dist.pattern == "plain":
        return MaterialParams(base_color, roughness, metallic)
    return MaterialParams(base_color, roughness, metallic, dist.pattern, pick(dist.pattern_palette),
                          round(float(rng.uniform(*dist.pattern_scale)), 6), round(float(rng.uniform(0, 100)), 6))


RANDOM_TEXTURES = ("mottled", "stripes", "speckled", "checker", "voronoi", "wave")  # render.random_textures


def sample_surfaces(config: Config, table_color: Vector3, rng: np.random.Generator) -> dict[str, MaterialParams]:
    """Bin and table surfaces of a scene: moulded polypropylene around the configured colour (a
    little lighter or darker, glossier or more matte, as mouldings and wear vary) and a table whose
    finish ranges from painted steel to worn laminate; with ``render.random_textures`` both get a
    random two-colour procedural texture instead (domain randomisation)."""
    colour = np.asarray(config.bin.color)
    surfaces = {
        "surface": MaterialParams(
            tuple(round(float(c), 6) for c in np.clip(colour * rng.uniform(0.85, 1.15) + rng.uniform(-0.02, 0.02, 3), 0, 1)),
            round(float(np.clip(config.bin.roughness + rng.uniform(-0.1, 0.1), 0.2, 0.8)), 6), 0.0,
            family="plastic", ior=round(float(rng.uniform(1.46, 1.5)), 6)),
        "table_surface": MaterialParams(table_color, round(float(rng.uniform(0.35, 0.9)), 6), 0.0,
                                        pattern="mottled", pattern_color=table_color,
                                        pattern_scale=round(float(rng.uniform(1.5, 4.0)), 6),
                                        pattern_seed=round(float(rng.uniform(0, 100)), 6), family="plastic"),
    }
    if config.render.random_textures:
        for key, surface in surfaces.items():
            surfaces[key] = _random_texture(surface, rng)
    return surfaces


def _random_texture(surface: MaterialParams, rng: np.random.Generator) -> MaterialParams:
    colours = rng.uniform(0.02, 0.9, (2, 3))
    return replace(surface, base_color=tuple(round(float(c), 6) for c in colours[0]),
                   pattern=RANDOM_TEXTURES[int(rng.integers(len(RANDOM_TEXTURES)))],
                   pattern_color=tuple(round(float(c), 6) for c in colours[1]),
                   pattern_scale=round(float(rng.uniform(2.0, 60.0)), 6),
                   pattern_seed=round(float(rng.uniform(0, 100)), 6))


# render.distractors: things left on a table beside a bin, sizes in metres
DISTRACTOR_SIZES = {
    "box": {"length_m": (0.05, 0.25), "width_m": (0.04, 0.18), "height_m": (0.02, 0.12)},
    "cylinder": {"radius_m": (0.02, 0.06), "height_m": (0.04, 0.16)},
    "sphere": {"radius_m": (0.02, 0.06)},
    "torus": {"major_radius_m": (0.03, 0.08), "minor_radius_m": (0.008, 0.02)},
    "plate": {"radius_m": (0.06, 0.14), "height_m": (0.006, 0.02)},
}
DISTRACTOR_FAMILIES = ("plastic", "cardboard", "rubber", "metal", "wood")
DISTRACTOR_REACH_M = 0.4  # placed up to this far beyond the bin's outer wall
DISTRACTOR_GAP_M = 0.01  # clearance to the bin and between distractors
DISTRACTOR_CANDIDATES = 32  # spots tried per distractor; one without a free spot is left out


@dataclass(frozen=True)
class Distractor:
    """An unlabelled thing standing on the table beside the bin: drawn, never simulated."""
    shape: str  # a key of DISTRACTOR_SIZES
    dimensions: dict[str, float]
    position: tuple[float, float, float]  # of the mesh's centre, world frame
    yaw_rad: float  # turn about the world z axis
    material: MaterialParams

    def mesh(self) -> trimesh.Trimesh:
        """In its own frame: centred, upright along z."""
        d = self.dimensions
        if self.shape == "box":
            return shapes.box(d["length_m"], d["width_m"], d["height_m"])
        if self.shape in ("cylinder", "plate"):
            return shapes.cylinder(d["radius_m"], d["height_m"])
        if self.shape == "sphere":
            return shapes.ellipsoid(d["radius_m"], d["radius_m"], d["radius_m"])
        return shapes.torus(d["major_radius_m"], d["minor_radius_m"])


def _seen(points: np.ndarray, views: list) -> np.ndarray:
    """(n, 3) world points -> whether any view's image holds each."""
    seen = np.zeros(len(points), bool)
    for view in views:
        cam = points @ view.T_cam_from_world[:3, :3].T + view.T_cam_from_world[:3, 3]
        z = np.maximum(cam[:, 2], 1e-9)
        u, v = ((cam / z[:, None]) @ view.intrinsics.K.T)[:, :2].T
        seen |= (cam[:, 2] > 0) & (u >= 0) & (u < view.intrinsics.width) & (v >= 0) & (v < view.intrinsics.height)
    return seen


def sample_distractors(config: Config, bin_params: BinParams, views: list, rng: np.random.Generator) -> list[Distractor]:
    """render.distractors things on the table (z = 0) around the bin: outside its outer footprint,
    apart from each other, each where a view sees its top; materials as plain drawn finishes, or
    random textures with render.random_textures. All from ``rng`` in a fixed order per distractor."""
    count = int(rng.integers(config.render.distractors[0], config.render.distractors[1] + 1))
    half = np.array([bin_params.outer_length_m, bin_params.outer_width_m]) / 2  # the built-in bin stands at (0, 0)
    found: list[Distractor] = []
    placed = np.empty((0, 3))  # x, y, footprint radius
    for _ in range(count):
        shape = list(DISTRACTOR_SIZES)[int(rng.integers(len(DISTRACTOR_SIZES)))]
        dims = {key: _r(rng.uniform(lo, hi)) for key, (lo, hi) in DISTRACTOR_SIZES[shape].items()}
        family = DISTRACTOR_FAMILIES[int(rng.integers(len(DISTRACTOR_FAMILIES)))]
        material = MaterialParams(tuple(_r(c) for c in rng.uniform(0.05, 0.85, 3)), _r(rng.uniform(0.25, 0.9)),
                                  1.0 if family == "metal" else 0.0)
        material = sample_finish(material, family, rng)
        if config.render.random_textures:
            material = _random_texture(material, rng)
        yaw = _r(rng.uniform(0, 2 * math.pi))
        xy = rng.uniform(-1, 1, (DISTRACTOR_CANDIDATES, 2)) * (half + DISTRACTOR_REACH_M)
        mesh = Distractor(shape, dims, (0.0, 0.0, 0.0), yaw, material).mesh()
        radius = float(np.linalg.norm(mesh.vertices[:, :2], axis=1).max())  # about z: the same at any yaw
        rest_z = -float(mesh.bounds[0, 2])
        free = (np.abs(xy) > half + radius + DISTRACTOR_GAP_M).any(axis=1)  # its footprint circle clears the bin
        if len(placed):
            apart = np.linalg.norm(xy[:, None] - placed[None, :, :2], axis=2) > placed[None, :, 2] + radius + DISTRACTOR_GAP_M
            free &= apart.all(axis=1)
        free &= _seen(np.column_stack([xy, np.full(len(xy), 2 * rest_z)]), views)
        if free.any():
            x, y = xy[int(np.argmax(free))]
            found.append(Distractor(shape, dims, (_r(x), _r(y), _r(rest_z)), yaw, material))
            placed = np.vstack([placed, [x, y, radius]])
    return found


@dataclass(frozen=True)
class ObjectInstance:
    instance_id: int  # >= 1; 0 is "no object" in the instance map
    template: str
    category_id: int
    collision: str
    dimensions: dict[str, float]
    material: MaterialParams
    wave: int
    # Spawn position: x, y in world; z above the wave's spawn base (rim or pile top, known only
    # after the previous wave has settled). Rotation as a unit quaternion (w, x, y, z).
    spawn_offset: tuple[float, float, float]
    spawn_quaternion: tuple[float, float, float, float]


@dataclass(frozen=True)
class AreaLight:
    position: tuple[float, float, float]
    size_m: float
    power_w: float
    temperature_k: float = 6500.0
    shape: str = "SQUARE"  # Blender's area shapes: SQUARE, RECTANGLE (size_m x size_y_m), DISK
    size_y_m: float = 0.0
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)  # where it points


@dataclass(frozen=True)
class Lighting:
    area_lights: list[AreaLight]
    hdri: str
    hdri_strength: float
    hdri_rotation_rad: float
    preset: str = "studio"
    intensity_ev: float = 0.0  # every light and the world scaled by 2**intensity_ev
    # a light around the lens, placed at each view's camera (offset along the view axis, metres)
    camera_light: AreaLight | None = None


def _r(value: float) -> float:
    return round(float(value), 6)


def sample_lighting(config: Config, studio: Lighting, bin_params: BinParams, rng: np.random.Generator) -> Lighting:
    """The scene's lighting preset, drawn from the appearance stream. ``studio`` (the area lights and
    world drawn from the scene stream, as before presets existed) is the 'studio' preset's set-up."""
    cfg = config.lighting
    preset = cfg.presets[int(rng.integers(len(cfg.presets)))]

    def kelvin(at_least: float = 0.0) -> float:  # daylight keeps to the upper part of the range
        lo, hi = cfg.color_temperature_k
        return _r(rng.uniform(min(max(lo, at_least), hi), hi))

    ev = _r(rng.uniform(*cfg.intensity_ev))
    world = dict(hdri=studio.hdri, hdri_rotation_rad=studio.hdri_rotation_rad, preset=preset, intensity_ev=ev)
    cx, cy = bin_params.centre_xy()
    if preset == "studio":
        lights = [replace(light, temperature_k=kelvin()) for light in studio.area_lights]
        return Lighting(lights, hdri_strength=studio.hdri_strength, **world)
    if preset == "hall_led":  # a grid of 600 x 600 mm ceiling panels, one colour temperature
        height, pitch, temperature = rng.uniform(2.6, 3.6), rng.uniform(1.2, 1.8), kelvin()
        shift = rng.uniform(-0.5, 0.5, 2) * pitch
        lights = [AreaLight((_r(cx + shift[0] + i * pitch), _r(cy + shift[1] + j * pitch), _r(height)), 0.6,
                            _r(rng.uniform(150.0, 300.0)), temperature, target=(_r(cx + shift[0] + i * pitch),
                                                                                 _r(cy + shift[1] + j * pitch), 0.0))
                  for i in (-1, 0, 1) for j in (-1, 0, 1)]
        return Lighting(lights, hdri_strength=_r(rng.uniform(0.05, 0.2)), **{**world, "hdri": "interior"})
    if preset == "ring_light":  # an LED ring around the lens, 2 cm behind it so no camera ray meets it
        ring = AreaLight((0.0, 0.0, 0.02), _r(rng.uniform(0.1, 0.2)), _r(rng.uniform(4.0, 12.0)), kelvin(5000.0),
                         shape="DISK")
        return Lighting([], hdri_strength=_r(rng.uniform(0.03, 0.12)), camera_light=ring, **world)
    if preset == "window":  # a tall window 1.5-2.5 m to one side, daylight, and the sky around
        azimuth, distance = rng.uniform(0, 2 * math.pi), rng.uniform(1.5, 2.5)
        window = AreaLight((_r(cx + distance * math.cos(azimuth)), _r(cy + distance * math.sin(azimuth)),
                            _r(rng.uniform(1.2, 2.0))), _r(rng.uniform(1.0, 1.6)), _r(rng.uniform(400.0, 900.0)),
                           kelvin(5500.0), shape="RECTANGLE", size_y_m=_r(rng.uniform(1.2, 1.8)),
                           target=(_r(cx), _r(cy), _r(bin_params.floor_z())))
        sky = ("courtyard", "city", "forest")[int(rng.integers(3))]
        return Lighting([window], hdri_strength=_r(rng.uniform(0.2, 0.6)), **{**world, "hdri": sky})
    return Lighting([], hdri_strength=_r(rng.uniform(0.6, 1.5)), **world)  # "hdri": the bundled worlds alone


@dataclass(frozen=True)
class View:
    view_id: int
    intrinsics: Intrinsics
    T_world_from_cam: np.ndarray  # 4x4, OpenCV camera frame

    @property
    def T_cam_from_world(self) -> np.ndarray:
        return np.linalg.inv(self.T_world_from_cam)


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


def random_quaternion(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """Uniform random rotation (Shoemake), as (w, x, y, z)."""
    u1, u2, u3 = rng.random(3)
    a, b = math.sqrt(1 - u1), math.sqrt(u1)
    x, y = a * math.sin(2 * math.pi * u2), a * math.cos(2 * math.pi * u2)
    z, w = b * math.sin(2 * math.pi * u3), b * math.cos(2 * math.pi * u3)
    return (w, x, y, z)


def _split_waves(count: int, waves: int) -> list[int]:
    waves = min(waves, count)
    return [i * waves // count for i in range(count)]


# Fill: the share of a pile's bulk volume its objects' convex hulls take (measured on dropped
# piles of the default classes, 0.61-0.70, bench/RESULTS.md), and the share of the free volume
# above the pile one wave may take.
PILE_PACKING = 0.65
WAVE_SHARE = 0.5
MIN_FREE_SHARE = 0.1  # a heap can rise above the rim's plane: later waves never plan on less free volume
# Spawn boxes fill about this share of their column (_spawn_offsets); a wave's column is kept
# within two bin depths, so no wave falls from high up (fast impacts need more substeps), while
# waves stay few (each takes 60-180 frames to settle, however small).
SPAWN_PACKING = 0.45
SPAWN_COLUMN_DEPTHS = 2
FILL_SPAWN_FOOTPRINT = 0.8  # fill waves land on a pile near the rim: spawned off the walls, they roll inwards


def _fill_waves(hull_volumes: list[float], box_volumes: list[float], inner_volume: float,
                column_m3: float) -> list[int]:
    """Waves for a fill: each wave's bulk (hull volume / PILE_PACKING) is at most WAVE_SHARE of the
    free volume left above the waves before it, so the pile grows to the rim, not over it; and its
    spawn boxes fit a column of ``column_m3``."""
    waves, wave, in_wave, spawn, pile = [], 0, 0.0, 0.0, 0.0
    for hull, box in zip(hull_volumes, box_volumes):
        bulk = hull / PILE_PACKING
        free = max(inner_volume - pile, MIN_FREE_SHARE * inner_volume)
        if in_wave and (in_wave + bulk > WAVE_SHARE * free or spawn + box > SPAWN_PACKING * column_m3):
            wave, pile, in_wave, spawn = wave + 1, pile + in_wave, 0.0, 0.0
        waves.append(wave)
        in_wave += bulk
        spawn += box
    return waves


SPAWN_CANDIDATES = 32
SPAWN_CLEARANCE_M = 0.002


def rotation_matrix(q: tuple[float, float, float, float]) -> np.ndarray:
    """3x3 rotation of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _spawn_offsets(boxes: list[tuple[np.ndarray, np.ndarray]], half_x: float, half_y: float, gap: float,
                   rng: np.random.Generator) -> list[tuple[float, float, float]]:
    """Spawn offsets for objects whose rotated vertices span the boxes (lo, hi) around their origin:
    disjoint boxes over the floor footprint, stacked bottom-up. Each box goes to the lowest of
    SPAWN_CANDIDATES random spots (x, y) at the height where it clears the boxes placed before it;
    largest first. A dense heap, so a wave falls from as low as it can (slow impacts settle sooner
    and need fewer substeps). Disjoint boxes mean the objects do not overlap either.
    """
    order = sorted(range(len(boxes)), key=lambda i: -float(np.prod(boxes[i][1] - boxes[i][0])))
    placed_lo, placed_hi = np.empty((0, 3)), np.empty((0, 3))
    offsets: list[tuple[float, float, float] | None] = [None] * len(boxes)
    c = SPAWN_CLEARANCE_M
    for i in order:
        lo, hi = boxes[i]
        ranges = []
        for axis, half in ((0, half_x), (1, half_y)):
            low, high = -half - lo[axis], half - hi[axis]
            ranges.append((low, high) if low <= high else ((low + high) / 2,) * 2)
        xy = np.column_stack([rng.uniform(*ranges[0], SPAWN_CANDIDATES), rng.uniform(*ranges[1], SPAWN_CANDIDATES)])
        z = np.full(SPAWN_CANDIDATES, gap - lo[2])
        if len(placed_lo):
            overlaps = np.ones((SPAWN_CANDIDATES, len(placed_lo)), bool)
            for axis in (0, 1):
                overlaps &= (xy[:, axis, None] + lo[axis] < placed_hi[None, :, axis] + c) & \
                            (xy[:, axis, None] + hi[axis] > placed_lo[None, :, axis] - c)
            rest = np.where(overlaps, placed_hi[None, :, 2] + c - lo[2], -np.inf)
            z = np.maximum(z, rest.max(axis=1))
        k = int(np.argmin(z))
        offset = np.round([xy[k, 0], xy[k, 1], z[k]], 9)
        offsets[i] = tuple(float(v) for v in offset)
        placed_lo = np.vstack([placed_lo, offset + lo])
        placed_hi = np.vstack([placed_hi, offset + hi])
    return offsets  # type: ignore[return-value]


# Difficulty steering (docs/labels.md, "Difficulty"): per target level, the object count range, whether a class must
# repeat (levels 4-5) or every class be unique (1-3), and a factor on the spawn gap (drop height).
LEVEL_STEERING = {
    1: ((1, 2), False, 0.3),
    2: ((2, 4), False, 1.0),
    3: ((4, 6), False, 3.0),
    4: ((3, 5), True, 1.0),
    5: ((10, 16), True, 3.0),
}


def target_level(mix: dict[int, float], scene_id: int) -> int:
    """Deterministic largest-remainder schedule: the first n scenes follow the mix as closely as possible."""
    levels = sorted(mix)
    total = sum(mix.values())
    assigned = {level: 0 for level in levels}
    chosen = levels[0]
    for k in range(scene_id + 1):
        chosen = max(levels, key=lambda lv: (mix[lv] / total * (k + 1) - assigned[lv], -lv))
        assigned[chosen] += 1
    return chosen


def _choose_classes(config: Config, rng: np.random.Generator, target: int | None) -> list[str]:
    names = sorted(n for n, w in config.objects.classes.items() if w > 0)
    weights = np.array([config.objects.classes[n] for n in names], dtype=float)
    p = weights / weights.sum()
    if target is None:
        count = int(rng.integers(config.objects.count[0], config.objects.count[1] + 1))
        return [names[i] for i in rng.choice(len(names), size=count, p=p)]
    (low, high), duplicates, _ = LEVEL_STEERING[target]
    if not duplicates:
        count = min(int(rng.integers(low, high + 1)), len(names))
        return [names[i] for i in rng.choice(len(names), size=count, replace=False, p=p)]
    count = int(rng.integers(max(low, 2), high + 1))
    repeated = names[int(rng.choice(len(names), p=p))]
    return [repeated, repeated] + [names[i] for i in rng.choice(len(names), size=count - 2, p=p)]


def sample_view(config: Config, bin_params: BinParams, rng: np.random.Generator, view_id: int) -> View:
    """A viewpoint on the configured spherical cap, looking at the bin floor (with jitter)."""
    cam = config.camera
    look_at_point = np.array([*bin_params.centre_xy(), bin_params.floor_z() + 0.04])
    look_at_point = look_at_point + rng.uniform(-cam.look_at_jitter_m, cam.look_at_jitter_m, 3)
    position = spherical_cap_position(look_at_point, rng.uniform(*cam.elevation_deg), rng.uniform(*cam.azimuth_deg),
                                      rng.uniform(*cam.distance_m))
    return View(view_id, intrinsics_from_config(cam), look_at(position, look_at_point))


def _bin_params(config: Config, library: Library) -> BinParams:
    return BinParams(**config.bin.model_dump(), authored_scene=library.authored_scene)


def _spawn_gap(config: Config, target: int | None) -> float:
    return config.objects.spawn_gap_m * (LEVEL_STEERING[target][2] if target else 1.0)


def _draft(template: ObjectTemplate, rng: np.random.Generator) -> tuple:
    """(template, dimensions, material, spawn rotation) of one object."""
    dims = {k: round(v, 9) for k, v in sample_dimensions(template, rng).items()}
    return template, dims, sample_material(template, rng), random_quaternion(rng)


def _spawn_box(library: Library, name: str, dimensions: dict, quaternion) -> tuple[np.ndarray, np.ndarray]:
    """Extent (lo, hi) of the object's vertices in its spawn rotation, around its origin (centre of mass)."""
    vertices = library.geometry(name, dimensions).mesh.vertices @ rotation_matrix(quaternion).T
    return vertices.min(axis=0), vertices.max(axis=0)


def _fill_drafts(config: Config, library: Library, bin_params: BinParams, rng: np.random.Generator) -> tuple[list, list]:
    """Objects drawn one by one until their convex hulls' volume reaches the fill share of the
    bin's inner volume; and their waves."""
    names = sorted(n for n, w in config.objects.classes.items() if w > 0)
    weights = np.array([config.objects.classes[n] for n in names], dtype=float)
    inner = bin_params.inner_volume()
    target = config.objects.fill * inner
    drafts, hulls = [], []
    while sum(hulls) < target:
        if len(drafts) == MAX_OBJECTS:
            raise ConfigError(f"objects.fill: {config.objects.fill} of this bin takes more than {MAX_OBJECTS} objects "
                              f"of these classes (the most a scene can hold): lower fill or use larger classes")
        draft = _draft(library.template(names[int(rng.choice(len(names), p=weights / weights.sum()))]), rng)
        drafts.append(draft)
        hulls.append(float(library.geometry(draft[0].name, draft[1]).mesh.convex_hull.volume))
    half_x, half_y = (FILL_SPAWN_FOOTPRINT * h for h in bin_params.inner_floor_half_extents())
    column = 4 * half_x * half_y * SPAWN_COLUMN_DEPTHS * (bin_params.rim_z() - bin_params.floor_z())
    box_volumes = []
    for template, dims, _, quaternion in drafts:
        lo, hi = _spawn_box(library, template.name, dims, quaternion)
        box_volumes.append(float(np.prod(hi - lo)))
    return drafts, _fill_waves(hulls, box_volumes, inner, column)


def _wave_offsets(bin_params: BinParams, boxes: list, spawn_gap: float, fill: bool,
                  rng: np.random.Generator) -> list[tuple[float, float, float]]:
    """Spawn offsets of one wave's objects: x, y in world, z above the wave's spawn base."""
    half_x, half_y = (h * (FILL_SPAWN_FOOTPRINT if fill else 1.0) for h in bin_params.inner_floor_half_extents())
    cx, cy = bin_params.centre_xy()
    return [(round(x + cx, 9), round(y + cy, 9), z) for x, y, z in _spawn_offsets(boxes, half_x, half_y, spawn_gap, rng)]


def redrop_spawn(config: Config, library: Library, recipe: SceneRecipe, wave: int,
                 attempt: int) -> dict[int, tuple[tuple[float, float, float], tuple[float, float, float, float]]]:
    """New spawn offsets and rotations for a wave that did not settle (attempt 1, 2, ...), drawn
    only from ``default_rng([seed, scene_id, 1000 + attempt, wave])``: the same in every process.
    Returns instance_id -> (offset, quaternion)."""
    rng = np.random.default_rng([recipe.seed, recipe.scene_id, 1000 + attempt, wave])
    members = [i for i in recipe.objects if i.wave == wave]
    quaternions = [tuple(round(float(c), 9) for c in random_quaternion(rng)) for _ in members]
    offsets = _wave_offsets(recipe.bin, [_spawn_box(library, i.template, i.dimensions, q)
                                         for i, q in zip(members, quaternions)],
                            _spawn_gap(config, recipe.target_difficulty), recipe.spawn_base == "pile", rng)
    return {i.instance_id: (o, q) for i, o, q in zip(members, offsets, quaternions)}


def sample_scene_recipe(config: Config, library: Library, scene_id: int) -> SceneRecipe:
    rng = np.random.default_rng([config.dataset.seed, scene_id])
    bin_params = _bin_params(config, library)

    mix = config.objects.difficulty_mix
    target = target_level(mix, scene_id) if mix else None
    spawn_gap = _spawn_gap(config, target)
    if config.objects.fill is None:
        drafts = [_draft(library.template(name), rng) for name in _choose_classes(config, rng, target)]
        waves = _split_waves(len(drafts), config.objects.waves)
    else:
        drafts, waves = _fill_drafts(config, library, bin_params, rng)
    count = len(drafts)
    boxes = [_spawn_box(library, t.name, d, q) for t, d, _, q in drafts]

    offsets: list = [None] * count
    for wave in sorted(set(waves)):
        members = [i for i in range(count) if waves[i] == wave]
        for i, offset in zip(members, _wave_offsets(bin_params, [boxes[i] for i in members], spawn_gap,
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

    light_cfg = config.lighting
    lights = []
    for _ in range(int(rng.integers(light_cfg.area_lights[0], light_cfg.area_lights[1] + 1))):
        lights.append(AreaLight(
            position=(round(float(rng.uniform(-0.5, 0.5)), 6), round(float(rng.uniform(-0.4, 0.4)), 6),
                      round(float(rng.uniform(*light_cfg.area_height_m)), 6)),
            size_m=round(float(rng.uniform(*light_cfg.area_size_m)), 6),
            power_w=round(float(rng.uniform(*light_cfg.area_power_w)), 6),
        ))
    lighting = Lighting(
        area_lights=lights,
        hdri=light_cfg.hdri[int(rng.integers(len(light_cfg.hdri)))],
        hdri_strength=round(float(rng.uniform(*light_cfg.hdri_strength)), 6),
        hdri_rotation_rad=round(float(rng.uniform(0, 2 * math.pi)), 6),
    )
    grey = float(rng.uniform(0.15, 0.45))
    table_color = tuple(round(grey * float(c), 6) for c in rng.uniform(0.9, 1.05, 3))
    appearance = np.random.default_rng([config.dataset.seed, scene_id, APPEARANCE_STREAM])
    objects = [replace(o, material=sample_finish(o.material, library.template(o.template).material.family, appearance))
               for o in objects]
    bin_params = replace(bin_params, **sample_surfaces(config, table_color, appearance))
    lighting = sample_lighting(config, lighting, bin_params, appearance)

    template = bin_params.authored_scene
    if template is not None and template.cameras:  # the authored camera rig replaces the sampled viewpoints
        views = [View(view_id, intrinsics_from_config(config.camera), template.cameras[view_id % len(template.cameras)])
                 for view_id in range(config.dataset.views_per_scene)]
    else:
        views = [sample_view(config, bin_params, rng, view_id) for view_id in range(config.dataset.views_per_scene)]
    distractors = sample_distractors(config, bin_params, views, appearance)  # the appearance stream's last draws
    return SceneRecipe(scene_id, config.dataset.seed, target, bin_params, table_color, objects, lighting, views,
                       spawn_base="rim" if config.objects.fill is None else "pile", distractors=distractors)
