"""Typed dataset configuration: schema, YAML loading, ``--set`` overrides.

Every field has a default and a description; ``binsynth config-docs`` prints them. Validation
errors are raised as :class:`ConfigError` with one line naming the file, key path and problem.
This is a schema: the files a config points at (templates, meshes, an authored scene) are read by
``generator.library.resolve``, right after the config; only a camera calibration file is read here,
because it fills in the camera fields that the saved config then records.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, ValidationError, field_validator, model_serializer, model_validator

from generator.errors import ConfigError
from generator.io.user_files import parse_yaml, read_yaml
from generator.schema import FloatRange, IntRange, Section
from generator.sensors import DEPTH_SENSORS
from generator.sensors.measurement import DepthRange
from generator.sensors.rgb import RgbSensorConfig
from generator.sensors.structured_light import MaterialResponse

# The CC0 world HDRIs that ship inside the bpy wheel (datafiles/studiolights/world).
MAX_OBJECTS = 999  # annotation ids are image_id * 1000 + instance_id (annotations/coco.py)
MAX_SCENES = 1_000_000  # scene folders are named with six digits (io/dataset_files.py)
MAX_FRAMES = 100_000  # a wave that has not settled in half an hour of simulated time at 60 fps never will
HDRI_NAMES = ("city", "courtyard", "forest", "interior", "night", "studio", "sunrise", "sunset")


class DatasetConfig(Section):
    scenes: int = Field(2, ge=1, le=MAX_SCENES, description="number of scenes (one physics drop each)")
    views_per_scene: int = Field(3, ge=1, le=999, description="camera viewpoints rendered per scene")
    seed: int = Field(0, ge=0, description="master seed; scene i uses the stream (seed, i)")
    min_visible_pixels: int = Field(
        50, ge=1, description="an object is annotated in a view iff it has at least this many visible pixels"
    )


class CalibrationRecord(Section):
    """What a calibration file said beyond the camera fields it set: its name and distortion model.
    The resolved config keeps this, not the path, so that a dataset needs neither the file nor the
    folder the tool was started in (its K, size and distortion are in the camera and sensor fields)."""
    file: str = Field(description="the calibration file's name, without its folder")
    model: str = Field(description="the distortion model it named")


class CameraConfig(Section):
    calibration: str | CalibrationRecord | None = Field(
        None, description="a calibration file of your camera (ROS camera_info YAML, or OpenCV FileStorage "
                          "YAML/XML with camera_matrix, distortion_coefficients, image_width, image_height): it "
                          "sets width, height, fx, fy, cx, cy; setting one of those to another value is an error. "
                          "The resolved config records {file, model} in its place",
        # unset, it is left out of saved configs, so those (and run records) stay as they were before it
        exclude_if=lambda path: path is None)
    width: int = Field(640, ge=8, le=8192, description="image width in pixels")
    height: int = Field(480, ge=8, le=8192, description="image height in pixels")
    fx: float | None = Field(None, gt=0, description="focal length in pixels (default: from focal_length_mm)")
    fy: float | None = Field(None, gt=0, description="vertical focal length in pixels (default: fx)")
    cx: float | None = Field(None, description="principal point x in pixels (default: width / 2)")
    cy: float | None = Field(None, description="principal point y in pixels (default: height / 2)")
    focal_length_mm: float = Field(4.0, gt=0, description="lens focal length, used when fx is not given")
    sensor_width_mm: float = Field(4.8, gt=0, description="sensor width, used when fx is not given")
    elevation_deg: FloatRange = Field((55.0, 90.0), description="view elevation above the bin floor plane")
    azimuth_deg: FloatRange = Field((0.0, 360.0), description="view azimuth around the bin centre")
    distance_m: FloatRange = Field((0.85, 1.15), description="camera distance to the look-at point")
    look_at_jitter_m: float = Field(0.03, ge=0, description="uniform jitter of the look-at point (x, y, z)")
    clip_start_m: float = Field(0.05, gt=0, description="near clipping distance")
    clip_end_m: float = Field(20.0, gt=0, description="far clipping distance")
    exposure: Literal["auto"] | float = Field(
        "auto", description="'auto' meters each view on the bin interior like an industrial camera's "
                            "auto-exposure (mean to mid-grey, bright parts kept below clipping); a number is a "
                            "fixed exposure in EV (stops, a factor 2**EV on the rendered light), in [-16, 16]")
    view_transform: Literal["standard", "agx"] = Field(
        "standard", description="linear light to 8-bit sRGB: 'standard' (a camera's linear response with the "
                                "sRGB curve, clipping) or 'agx' (Blender's AgX, a soft highlight roll-off)")

    @model_validator(mode="before")
    @classmethod
    def _from_calibration_file(cls, data):
        # The file's resolution and K are written into the fields, so the resolved config records the
        # K it rendered with and reloads as it is; a different explicit value is a conflict, never
        # silently overridden either way.
        if not isinstance(data, dict) or data.get("calibration") is None:
            return data
        if not isinstance(data["calibration"], str):
            return data  # the field's own type check reports it
        from generator.geometry.calibration import load_calibration

        calibration = load_calibration(data["calibration"])
        data = dict(data)
        for key, value in calibration.camera_fields().items():
            given = data.get(key)
            if given is not None and not (isinstance(given, (int, float)) and not isinstance(given, bool)
                                          and math.isclose(given, value, rel_tol=1e-12, abs_tol=1e-12)):
                raise ConfigError(f"camera.{key} is {given!r} but calibration file {data['calibration']} sets "
                                  f"{key} {value!r}: remove camera.{key} (the calibration file sets the resolution and K)")
            data[key] = value
        data["calibration"] = {"file": calibration.file, "model": calibration.model}
        return data

    @field_validator("exposure", mode="before")
    @classmethod
    def _exposure_word_or_number(cls, value):
        # one clear line instead of pydantic's report on each member of the union
        if value == "auto" or (isinstance(value, (int, float)) and not isinstance(value, bool)
                               and math.isfinite(value) and -16 <= value <= 16):
            return value
        raise ValueError("exposure must be 'auto' or an EV in [-16, 16]")

    @model_validator(mode="after")
    def _elevation_in_cap(self):
        lo, hi = self.elevation_deg
        if lo <= 0 or hi > 90:
            raise ValueError("elevation_deg must lie in (0, 90]")
        return self

    @model_validator(mode="after")
    def _physical(self):
        if self.distance_m[0] <= self.clip_start_m:
            raise ValueError("distance_m must be larger than clip_start_m (the camera would clip the bin)")
        if self.clip_end_m <= self.distance_m[1]:
            raise ValueError("clip_end_m must be larger than distance_m (the camera would clip the bin)")
        if not (-720 <= self.azimuth_deg[0] and self.azimuth_deg[1] <= 720):
            raise ValueError("azimuth_deg must lie in [-720, 720]")
        for key, value, size in (("cx", self.cx, self.width), ("cy", self.cy, self.height)):
            if value is not None and not 0 <= value <= size:
                raise ValueError(f"{key} must lie inside the image, in [0, {size}]")
        return self


class BinConfig(Section):
    """A small load carrier; defaults are a standard 600 x 400 mm euro container."""

    outer_length_m: float = Field(0.6, gt=0.05, le=3, description="outer length at the rim (x)")
    outer_width_m: float = Field(0.4, gt=0.05, le=3, description="outer width at the rim (y)")
    height_m: float = Field(0.175, gt=0.02, le=2, description="outer height")
    wall_thickness_m: float = Field(0.006, gt=0.001, le=0.05, description="wall thickness")
    floor_thickness_m: float = Field(0.006, gt=0.001, le=0.05, description="floor thickness")
    draft_angle_deg: float = Field(2.0, ge=0, le=10, description="wall draft: the bin narrows towards the floor")
    corner_radius_m: float = Field(0.03, ge=0, description="outer corner radius seen from above")
    color: tuple[Annotated[float, Field(ge=0, le=1)], Annotated[float, Field(ge=0, le=1)],
                 Annotated[float, Field(ge=0, le=1)]] = Field((0.62, 0.04, 0.03), description="linear RGB base colour, 0-1")
    roughness: float = Field(0.45, ge=0, le=1, description="surface roughness (polypropylene)")
    template_blend: str | None = Field(
        None, description="an authored scene (.blend saved by the add-on's 'Save scene template', with its "
                          ".blend.json): its tagged bin, table, spawn volume, lights and cameras replace the "
                          "procedural bin, table, lights and viewpoints (the fields above are then unused)")
    klt: Literal["3147", "4147", "4280", "6147", "6280"] | None = Field(
        None, description="a VDA KLT by name (footprint 300x200 to 600x400 mm, heights 147 and 280 mm) with "
                          "stacking rim, outer ribs and handle openings: it sets the outer size, height, wall, "
                          "floor, draft and corner radius (giving one of those as well is allowed only with the "
                          "KLT's value); unset: the plain euro container of the fields above",
        exclude_if=lambda klt: klt is None)  # unset, saved configs and run records stay as they were

    @model_validator(mode="before")
    @classmethod
    def _from_klt(cls, data):
        if not isinstance(data, dict) or data.get("klt") is None:
            return data
        from generator.geometry import bins

        data = dict(data)
        data["klt"] = str(data["klt"])  # YAML reads `klt: 6147` as a number
        if data["klt"] not in bins.KLT_SIZES:
            return data  # the field's own check names the known sizes
        size = bins.KLT_SIZES[data["klt"]]
        for key, value in (("outer_length_m", size.length_m), ("outer_width_m", size.width_m),
                           ("height_m", size.height_m), ("wall_thickness_m", bins.KLT_WALL_M),
                           ("floor_thickness_m", bins.KLT_FLOOR_M), ("draft_angle_deg", bins.KLT_DRAFT_DEG),
                           ("corner_radius_m", bins.KLT_CORNER_RADIUS_M)):
            given = data.get(key)
            if given is not None and not (isinstance(given, (int, float)) and math.isclose(given, value, abs_tol=1e-12)):
                raise ValueError(f"{key} is {given!r} but klt {data['klt']} has {value!r}: leave {key} out")
            data[key] = value
        return data

    @model_validator(mode="after")
    def _consistent(self):
        half_min = min(self.outer_length_m, self.outer_width_m) / 2
        if self.corner_radius_m >= half_min:
            raise ValueError("corner_radius_m must be smaller than half the outer width")
        if self.floor_thickness_m >= self.height_m:
            raise ValueError("floor_thickness_m must be smaller than height_m")
        shrink = self.wall_thickness_m + self.height_m * _tan_deg(self.draft_angle_deg)
        if shrink >= half_min:
            raise ValueError("walls and draft leave no floor: reduce wall_thickness_m or draft_angle_deg")
        return self


def _tan_deg(deg: float) -> float:
    return math.tan(math.radians(deg))


class ObjectsConfig(Section):
    count: IntRange = Field((8, 12), description="objects per scene, sampled uniformly in [low, high]")
    classes: dict[str, float] = Field(
        default_factory=lambda: {"box": 1.0, "can": 1.0, "bottle": 1.0, "mug": 1.0, "bowl": 1.0, "fruit": 1.0},
        description="template name -> sampling weight (templates/objects/<name>.yaml)",
    )
    fill: float | None = Field(
        None, ge=0.05, le=0.6,
        description="instead of count: objects are added until their convex hulls' volume reaches this share of the "
                    "bin's inner volume, dropped in automatic waves sized to the free volume above the pile "
                    "(count and waves must then be left out)",
        exclude_if=lambda fill: fill is None)  # unset, saved configs and run records stay as they were
    waves: int = Field(1, ge=1, le=10, description="drop the objects in this many successive waves")
    spawn_gap_m: float = Field(0.03, ge=0, le=2, description="clearance above the rim (or pile) where spawning starts")
    difficulty_mix: dict[int, float] | None = Field(
        None, description="target share of scenes per difficulty level 1-5 (e.g. {1: 0.2, ..., 5: 0.2}); when set, "
                          "each scene's object count, duplicates and drop height are steered to its target level "
                          "and `count` is ignored",
    )

    mesh_paths: list[str] = Field(
        default_factory=list,
        description="user meshes (OBJ, PLY, STL, glTF/GLB): files or folders of classes, also the YCB download "
                    "layout; each becomes a class named after the file (or folder), with an optional sidecar "
                    "<name>.yaml (or <folder>/binsynth.yaml) setting template fields, units and scale",
    )

    @model_validator(mode="before")
    @classmethod
    def _fill_or_count(cls, data):
        if isinstance(data, dict) and data.get("fill") is not None:
            for key in ("count", "waves", "difficulty_mix"):
                if data.get(key) is not None:
                    raise ValueError(f"fill and {key} exclude each other: fill sets the object count and the waves")
        return data

    @model_serializer(mode="wrap")
    def _without_count_when_filled(self, handler):
        # With fill, count and waves are unused: a saved config leaves them out, so it loads again.
        data = handler(self)
        if self.fill is not None:
            data.pop("count", None)
            data.pop("waves", None)
        return data

    @model_validator(mode="after")
    def _consistent(self):
        if self.count[0] < 1:
            raise ValueError("count must be at least 1: an empty bin has nothing to label")
        if self.count[1] > MAX_OBJECTS:
            raise ValueError(f"count must be at most {MAX_OBJECTS} (annotation ids hold up to {MAX_OBJECTS} instances per view)")
        if not self.classes:
            raise ValueError("classes must name at least one template")
        for name, weight in self.classes.items():
            if weight < 0:
                raise ValueError(f"weight of {name!r} must be >= 0")
        if sum(self.classes.values()) <= 0:
            raise ValueError("class weights must not all be zero")
        if self.difficulty_mix is not None:
            if not self.difficulty_mix or set(self.difficulty_mix) - {1, 2, 3, 4, 5}:
                raise ValueError("difficulty_mix keys must be difficulty levels 1 to 5")
            if any(v < 0 for v in self.difficulty_mix.values()) or sum(self.difficulty_mix.values()) <= 0:
                raise ValueError("difficulty_mix shares must be >= 0 and not all zero")
        return self


class PhysicsConfig(Section):
    fps: int = Field(60, ge=10, le=1000, description="simulation frames per second")
    substeps_per_frame: int = Field(4, ge=1, le=100, description="rigid-body substeps per frame once a wave has "
                                                                 "landed (more while bodies move fast: sized to the "
                                                                 "thinnest collision piece)")
    solver_iterations: int = Field(20, ge=1, le=1000, description="constraint solver iterations")
    max_frames: int = Field(400, ge=10, le=MAX_FRAMES, description="frames a wave may take to settle before it is dropped again")
    redrops: int = Field(2, ge=0, le=20, description="times a wave that has not settled within max_frames is dropped "
                                                     "again from new spawn poses (seeded); a scene whose wave "
                                                     "still does not settle is skipped, never rendered")
    settle_frames: int = Field(8, ge=1, description="frames over which every body must stay calm to call a wave "
                                                     "settled")
    settle_linear_speed: float = Field(0.02, gt=0, description="calm: over those frames no body strays from where it "
                                                               "was further than moving at this speed would take it "
                                                               "(m/s)")
    settle_angular_speed: float = Field(0.3, gt=0, description="... nor turns further than turning at this speed "
                                                               "(rad/s)")
    collision_margin_m: float = Field(0.0005, ge=0, le=0.01, description="Bullet collision margin")
    friction: float = Field(0.6, ge=0, le=10, description="friction of objects and bin")
    restitution: float = Field(0.1, ge=0, le=1, description="bounciness of objects and bin")
    linear_damping: float = Field(0.1, ge=0, le=1, description="share of linear speed lost per second")
    angular_damping: float = Field(0.6, ge=0, le=1, description="share of spin lost per second (rolling resistance)")
    deactivation: bool = Field(True, description="let Bullet put bodies to sleep once they have stayed below the "
                                                 "settle speeds for 2 s (they stop jittering and cost nothing)")
    freeze_settled_waves: bool = Field(True, description="while a wave drops, only it and the wave below move; "
                                                         "older settled waves are passive colliders")
    cloth_fps: int = Field(25, ge=10, le=1000, description="deformable waves: cloth frames per simulated second "
                                                          "(25 is Blender's own cloth clock); settle_frames and "
                                                          "max_frames count these frames for a sheet")
    cloth_quality: int = Field(3, ge=1, le=50, description="deformable waves: Blender's cloth solver steps per frame")
    cloth_settle_speed: float = Field(0.04, gt=0, description="deformable waves: a sheet is calm when over "
                                                              "settle_frames its vertices have strayed on average "
                                                              "no further than moving at this speed would take "
                                                              "them (m/s); film fluttering at a contact is not "
                                                              "waited for")
    cloth_collision_quality: int = Field(4, ge=1, le=20, description="deformable waves: collision passes per "
                                                                     "cloth step (fewer let film through thin parts)")

    @model_validator(mode="after")
    def _settling_fits(self):
        if self.settle_frames > self.max_frames:  # no wave could ever be called settled: every scene skipped
            raise ValueError(f"settle_frames ({self.settle_frames}) must not exceed max_frames ({self.max_frames})")
        return self


class LightingConfig(Section):
    area_lights: IntRange = Field((1, 2), description="number of area lights above the bin")
    area_power_w: FloatRange = Field((15.0, 45.0), description="power of each area light")
    area_size_m: FloatRange = Field((0.3, 0.8), description="edge length of each square area light")
    area_height_m: FloatRange = Field((1.0, 1.6), description="height of the area lights above the table")
    hdri: list[str] = Field(
        default_factory=lambda: ["city", "courtyard", "forest", "interior", "studio", "sunrise", "sunset"],
        description="world HDRIs (names of the CC0 studio lights shipped in the bpy wheel)",
    )
    hdri_strength: FloatRange = Field((0.3, 1.0), description="world strength")
    presets: list[Literal["studio", "hall_led", "ring_light", "window", "hdri"]] = Field(
        default_factory=lambda: ["studio"],
        description="lighting set-ups, one drawn per scene: 'studio' (the area lights and world above), "
                    "'hall_led' (overhead LED panels of a hall), 'ring_light' (a light around the camera lens, "
                    "moving with it), 'window' (daylight from a window beside the bin), 'hdri' (a bundled world "
                    "HDRI alone)")
    color_temperature_k: FloatRange = Field((3000.0, 6500.0), description="colour temperature of the lamps, "
                                                                          "drawn per scene (daylight: its upper part)")
    intensity_ev: FloatRange = Field((-1.0, 1.0), description="per scene, every light and the world are scaled by "
                                                              "2**EV drawn here (auto exposure evens it out)")

    @model_validator(mode="after")
    def _physical(self):
        if self.area_lights[0] < 0 or self.area_lights[1] > 16:
            raise ValueError("area_lights must lie in [0, 16]")
        for key in ("area_power_w", "area_size_m", "area_height_m"):
            if getattr(self, key)[0] <= 0:
                raise ValueError(f"{key} must be positive")
        if self.hdri_strength[0] < 0:
            raise ValueError("hdri_strength must be >= 0")
        if self.area_lights[1] == 0 and self.hdri_strength[1] == 0 and "studio" in self.presets:
            raise ValueError("no area light and a dark world: every image would be black")
        if not self.presets:
            raise ValueError("presets must name at least one lighting set-up")
        if not (1000 <= self.color_temperature_k[0] and self.color_temperature_k[1] <= 12000):
            raise ValueError("color_temperature_k must lie in [1000, 12000] K")
        if not (-4 <= self.intensity_ev[0] and self.intensity_ev[1] <= 4):
            raise ValueError("intensity_ev must lie in [-4, 4] (beyond it noise or clipping outgrow auto exposure)")
        return self

    @model_validator(mode="after")
    def _known_hdris(self):
        if not self.hdri:
            raise ValueError("hdri must name at least one world HDRI")
        unknown = [name for name in self.hdri if name not in HDRI_NAMES]
        if unknown:
            raise ValueError(f"unknown HDRI {unknown[0]!r} (known: {', '.join(HDRI_NAMES)})")
        return self


class RenderConfig(Section):
    samples: int = Field(6, ge=1, le=65536, description="Cycles samples per pixel (maximum with adaptive sampling)")
    adaptive_threshold: float = Field(0.0, ge=0, le=1, description="adaptive sampling noise threshold; 0 = off")
    denoiser: Literal["openimagedenoise", "none"] = Field("openimagedenoise", description="denoiser")
    denoise_guides: Literal["none", "albedo", "albedo_normal"] = Field(
        "albedo_normal", description="guide passes given to the denoiser"
    )
    denoise_quality: Literal["high", "balanced", "fast"] = Field("high", description="OpenImageDenoise quality")
    denoise_prefilter: Literal["none", "fast", "accurate"] = Field("fast", description="guide prefiltering")
    max_bounces: int = Field(8, ge=0, le=1024, description="total light path bounces")
    clamp_indirect: float = Field(10.0, ge=0, description="clamp indirect light samples (fireflies); 0 = off")
    caustics: bool = Field(True, description="reflective and refractive caustics")
    light_tree: bool = Field(False, description="Cycles light tree (costs time with few lights)")
    tile_size: int = Field(2048, ge=8, le=8192, description="render tile size in pixels")
    threads: int = Field(0, ge=0, le=1024, description="CPU threads; 0 = all cores")
    device: Literal["auto", "cpu", "gpu"] = Field(
        "auto", description="Cycles device: auto = a GPU when Cycles lists one (OptiX, then CUDA, HIP, oneAPI, Metal), "
                            "else the CPU; gpu = refused where there is none; cpu. Noise differs between devices",
        exclude_if=lambda device: device == "auto")  # unset, saved configs and run records stay as they were
    random_textures: bool = Field(False, description="domain randomisation: random two-colour procedural textures "
                                                     "(noise, stripes, checker, cells, waves) on the bin, the table "
                                                     "and the distractors")
    distractors: IntRange = Field(
        (0, 0), description="unlabelled things (boxes, cylinders, balls, rings, plates) per scene, sampled in [low, "
                            "high], lying on the table around the bin: seen, not simulated, 'scene' in the labels",
        exclude_if=lambda value: tuple(value) == (0, 0))  # unset, saved configs and run records stay as they were

    @field_validator("distractors")
    @classmethod
    def _distractor_count(cls, value):
        if value[0] < 0 or value[1] > 32:  # more would crowd a table around one bin
            raise ValueError("distractors are 0 to 32 per scene")
        return value


class LabelsConfig(Section):
    relation_min_pixels: int = Field(20, ge=1, description="pixels of U_b seen as a needed for the edge a -> b")
    fragment_min_pixels: int = Field(20, ge=1, description="a visible piece counts as a fragment from this size")
    fragment_min_fraction: float = Field(0.05, ge=0, le=1, description="... and from this share of |V|")
    level1_layer_limit: int = Field(2, ge=1, le=4, description="difficulty 1 needs every layer below this")
    keypoint_depth_tol_m: float = Field(0.01, gt=0, description="a keypoint is visible (v=2) when the rendered "
                                                                "depth at its pixel is within this of its own")
    superquadric_max_parts: int = Field(6, ge=1, le=32, description="mesh classes are fitted with at most this many "
                                                                    "superquadric parts")
    superquadric_min_volume_share: float = Field(
        0.03, ge=0, lt=1, description="convex parts of a mesh below this share of its volume are dropped before fitting")


class GraspsConfig(Section):
    """Grasp labels (docs/config.md, "Grasp labels"): suction and parallel-jaw grasps per object."""

    enabled: bool = Field(False, description="label suction and parallel-jaw grasps (scenes/<id>/grasps*.json, "
                                             "annotation 'grasps')")
    approach_cone_deg: float = Field(60.0, gt=0, le=180, description="a grasp is reachable when its approach lies "
                                                                     "within this angle of straight down")
    per_annotation: int = Field(3, ge=0, le=100, description="best grasps of each type copied into each annotation")
    suction_candidates: int = Field(64, ge=1, le=4096, description="contact points sampled per object")
    suction_radius_m: float = Field(0.01, gt=0, le=0.1, description="suction cup (rim) radius")
    suction_vacuum_force_n: float = Field(25.0, gt=0, le=10000, description="vacuum force of the cup (pressure "
                                                                           "difference times the cup's area)")
    suction_friction: float = Field(0.5, gt=0, le=5, description="friction coefficient of the cup's rim")
    suction_seal_tolerance_m: float = Field(0.003, gt=0, le=0.05, description="the rim seals when the surface "
                                                                             "under it departs from a plane by "
                                                                             "at most this (max - min height)")
    suction_rim_points: int = Field(16, ge=4, le=256, description="points on the rim ring checked for the seal")
    suction_cup_height_m: float = Field(0.02, gt=0, le=0.5, description="height of the cup (collision model)")
    suction_shaft_radius_m: float = Field(0.008, gt=0, le=0.1, description="radius of the tool shaft above the cup")
    suction_shaft_length_m: float = Field(0.2, gt=0, le=2, description="length of the tool shaft")
    jaw_pairs: int = Field(48, ge=1, le=4096, description="antipodal contact pairs sampled per object")
    jaw_approaches: int = Field(6, ge=1, le=64, description="approach directions around each pair's closing axis")
    jaw_friction: float = Field(0.5, gt=0, le=5, description="finger friction coefficient: a pair is force "
                                                             "closure when its minimum friction is at most this")
    jaw_min_opening_m: float = Field(0.0, ge=0, le=1, description="narrowest contact width the jaw can hold")
    jaw_max_opening_m: float = Field(0.085, gt=0, le=1, description="widest opening of the jaw")
    jaw_clearance_m: float = Field(0.005, ge=0, le=0.1, description="the open jaw leaves this much room beside "
                                                                    "each contact (collision model)")
    jaw_finger_width_m: float = Field(0.02, gt=0, le=0.2, description="finger width, across the closing plane")
    jaw_finger_thickness_m: float = Field(0.01, gt=0, le=0.1, description="finger thickness along the closing axis "
                                                                          "(also the palm's)")
    jaw_finger_length_m: float = Field(0.05, gt=0, le=0.5, description="finger length along the approach")
    jaw_depth_m: float = Field(0.03, gt=0, le=0.5, description="how far the fingertips reach past the object's "
                                                               "nearest point under the open jaw")

    @model_validator(mode="after")
    def _gripper(self):
        if self.suction_shaft_radius_m > self.suction_radius_m:
            raise ValueError("suction_shaft_radius_m must not exceed suction_radius_m")
        if self.jaw_depth_m + self.jaw_clearance_m > self.jaw_finger_length_m:
            raise ValueError("jaw_depth_m plus jaw_clearance_m must not exceed jaw_finger_length_m "
                             "(the palm would meet the object)")
        if self.jaw_min_opening_m + 2 * self.jaw_clearance_m >= self.jaw_max_opening_m:
            raise ValueError("jaw_max_opening_m must exceed jaw_min_opening_m plus twice jaw_clearance_m")
        return self


def _depth_models() -> str:
    described = [f"'{name}' ({sensor.summary})" for name, sensor in DEPTH_SENSORS.items()]
    return ", ".join(described[:-1]) + " or " + described[-1]


class _DepthModelChoice(Section):
    model: Literal[tuple(DEPTH_SENSORS)] = Field("none", description=_depth_models())


class DepthSensorConfig(MaterialResponse, *reversed([s.params for s in DEPTH_SENSORS.values() if s.params]),
                        DepthRange, _DepthModelChoice):
    """A depth camera's measurement beside the ground-truth depth (docs/labels.md, "Sensor depth"): the
    model, its range, every model's own section in table order (``generator.sensors.DEPTH_SENSORS``; the
    bases of a pydantic model give their fields last base first), the material response last."""


class SensorConfig(Section):
    depth: DepthSensorConfig = DepthSensorConfig()
    rgb: RgbSensorConfig = RgbSensorConfig()


class Config(Section):
    dataset: DatasetConfig = DatasetConfig()
    camera: CameraConfig = CameraConfig()
    bin: BinConfig = BinConfig()
    objects: ObjectsConfig = ObjectsConfig()
    physics: PhysicsConfig = PhysicsConfig()
    lighting: LightingConfig = LightingConfig()
    render: RenderConfig = RenderConfig()
    labels: LabelsConfig = LabelsConfig()
    grasps: GraspsConfig = GraspsConfig()
    sensor: SensorConfig = SensorConfig()

    @model_validator(mode="before")
    @classmethod
    def _distortion_from_calibration(cls, data):
        # A calibration file's lens distortion is the colour camera's, as its K is the camera's.
        camera = data.get("camera") if isinstance(data, dict) else None
        path = camera.get("calibration") if isinstance(camera, dict) else None
        if not isinstance(path, str):
            return data
        from generator.geometry.calibration import load_calibration

        distortion = load_calibration(path).brown_conrady()
        if not any(distortion):
            return data
        sensor = data.get("sensor") if isinstance(data.get("sensor"), dict) else {}
        rgb = sensor.get("rgb") if isinstance(sensor.get("rgb"), dict) else {}
        given = rgb.get("distortion")
        if given is not None and (not isinstance(given, (list, tuple)) or len(given) != len(distortion) or
                                  not all(math.isclose(float(g), d, rel_tol=1e-12, abs_tol=1e-12)
                                          for g, d in zip(given, distortion))):
            raise ConfigError(f"sensor.rgb.distortion is {given!r} but calibration file {path} sets {list(distortion)}: "
                              "remove sensor.rgb.distortion (the calibration file sets the lens)")
        return {**data, "sensor": {**sensor, "rgb": {**rgb, "distortion": list(distortion)}}}

    @model_validator(mode="after")
    def _sensor_fits_camera(self):
        if self.camera.view_transform != "standard" and not self.sensor.rgb.ideal:
            raise ValueError("sensor.rgb noise, vignetting and white_balance_error model a linear camera: they need "
                             "camera.view_transform standard")
        depth_sensor = DEPTH_SENSORS[self.sensor.depth.model]
        if not any(self.sensor.rgb.distortion) and depth_sensor.check_camera is None:
            return self
        from generator.geometry.camera import intrinsics_from_config
        from generator.geometry.lens import ideal_canvas

        camera = intrinsics_from_config(self.camera)
        # refuses a lens that folds back (None for a pinhole), at the same small cost at any resolution
        canvas = ideal_canvas(camera, self.sensor.rgb.distortion)
        if depth_sensor.check_camera is not None:  # refused now, not after the output folder is made
            # depth sensors measure on the colour camera's pinhole canvas
            depth_sensor.check_camera(self.sensor.depth, camera.fx, canvas.width if canvas else camera.width)
        return self

    def to_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json")


def parse_override(text: str) -> tuple[list[str], Any]:
    """``a.b.c=value`` -> (["a", "b", "c"], value parsed as YAML)."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {text!r}: expected key.path=value")
    return key.strip().split("."), parse_yaml(raw, f"--set {text!r}")


def apply_overrides(raw: dict[str, Any], overrides: list[str], source: str) -> dict[str, Any]:
    result = _deep_copy(raw)
    for text in overrides:
        path, value = parse_override(text)
        node = result
        for part in path[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"{source}: --set {text}: {part!r} is not a section")
            node = child
        node[path[-1]] = value
    return result


def _deep_copy(value):
    if isinstance(value, dict):
        return {k: _deep_copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_deep_copy(v) for v in value]
    return value


def validate(raw: Any, source: str) -> Config:
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: top level must be a mapping of sections, got {type(raw).__name__}")
    try:
        return Config.model_validate(raw)
    except ValidationError as exc:
        cause = exc.errors()[0].get("ctx", {}).get("error")
        if isinstance(cause, ConfigError):  # a file the config names has its own problem: it names that file
            raise ConfigError(str(cause)) from None
        raise ConfigError(f"{source}: {_describe(exc)}") from None


def _describe(exc: ValidationError) -> str:
    first = exc.errors()[0]
    loc = ".".join(str(p) for p in first["loc"])
    if first["type"] == "extra_forbidden":
        return f"{loc}: unknown key"
    message = first["msg"]
    if message.startswith("Value error, "):
        message = message[len("Value error, "):]
    more = f" (and {exc.error_count() - 1} more problem(s))" if exc.error_count() > 1 else ""
    given = first.get("input")
    got = "" if isinstance(given, dict) else f", got {given!r}"  # a section's own check names its keys itself
    # a check across sections names its keys itself
    return f"{loc}: {message}{got}{more}" if loc else f"{message}{more}"


def load_config(path: str | Path, overrides: list[str] | None = None) -> Config:
    source = str(path)
    raw = read_yaml(Path(path), "config")
    if raw is not None and not isinstance(raw, dict):
        raise ConfigError(f"{source}: top level must be a mapping of sections")
    return validate(apply_overrides(raw or {}, overrides or [], source), source)


def describe_defaults() -> str:
    """Every field with its default and description, as indented text."""
    lines: list[str] = []

    def walk(model: type[BaseModel], indent: str) -> None:
        for name, field in model.model_fields.items():
            annotation = field.annotation
            if isinstance(annotation, type) and issubclass(annotation, BaseModel):
                lines.append(f"{indent}{name}:")
                walk(annotation, indent + "  ")
                continue
            default = field.get_default(call_default_factory=True)
            lines.append(f"{indent}{name}: {default!r}  # {field.description}")

    walk(Config, "")
    return "\n".join(lines)
