"""The lights and the world of a scene: the studio set-up drawn from the scene stream, then the
scene's lighting preset from the appearance stream."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from generator.config import Config, LightingConfig
from generator.recipe.bin_params import BinParams
from generator.recipe.rounding import round6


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


def sample_studio(cfg: LightingConfig, rng: np.random.Generator) -> Lighting:
    """Area lights over the bin and a bundled world (the draws of the scene stream, as before presets existed)."""
    lights = []
    for _ in range(int(rng.integers(cfg.area_lights[0], cfg.area_lights[1] + 1))):
        lights.append(AreaLight(
            position=(round6(rng.uniform(-0.5, 0.5)), round6(rng.uniform(-0.4, 0.4)),
                      round6(rng.uniform(*cfg.area_height_m))),
            size_m=round6(rng.uniform(*cfg.area_size_m)),
            power_w=round6(rng.uniform(*cfg.area_power_w)),
        ))
    return Lighting(
        area_lights=lights,
        hdri=cfg.hdri[int(rng.integers(len(cfg.hdri)))],
        hdri_strength=round6(rng.uniform(*cfg.hdri_strength)),
        hdri_rotation_rad=round6(rng.uniform(0, 2 * math.pi)),
    )


def sample_lighting(config: Config, studio: Lighting, bin_params: BinParams, rng: np.random.Generator) -> Lighting:
    """The scene's lighting preset, drawn from the appearance stream. ``studio`` (the area lights and
    world drawn from the scene stream, as before presets existed) is the 'studio' preset's set-up."""
    cfg = config.lighting
    preset = cfg.presets[int(rng.integers(len(cfg.presets)))]

    def kelvin(at_least: float = 0.0) -> float:  # daylight keeps to the upper part of the range
        lo, hi = cfg.color_temperature_k
        return round6(rng.uniform(min(max(lo, at_least), hi), hi))

    ev = round6(rng.uniform(*cfg.intensity_ev))
    world = dict(hdri=studio.hdri, hdri_rotation_rad=studio.hdri_rotation_rad, preset=preset, intensity_ev=ev)
    cx, cy = bin_params.centre_xy()
    if preset == "studio":
        lights = [replace(light, temperature_k=kelvin()) for light in studio.area_lights]
        return Lighting(lights, hdri_strength=studio.hdri_strength, **world)
    if preset == "hall_led":  # a grid of 600 x 600 mm ceiling panels, one colour temperature
        height, pitch, temperature = rng.uniform(2.6, 3.6), rng.uniform(1.2, 1.8), kelvin()
        shift = rng.uniform(-0.5, 0.5, 2) * pitch
        lights = [AreaLight((round6(cx + shift[0] + i * pitch), round6(cy + shift[1] + j * pitch), round6(height)), 0.6,
                            round6(rng.uniform(150.0, 300.0)), temperature,
                            target=(round6(cx + shift[0] + i * pitch), round6(cy + shift[1] + j * pitch), 0.0))
                  for i in (-1, 0, 1) for j in (-1, 0, 1)]
        return Lighting(lights, hdri_strength=round6(rng.uniform(0.05, 0.2)), **{**world, "hdri": "interior"})
    if preset == "ring_light":  # an LED ring around the lens, 2 cm behind it so no camera ray meets it
        ring = AreaLight((0.0, 0.0, 0.02), round6(rng.uniform(0.1, 0.2)), round6(rng.uniform(4.0, 12.0)), kelvin(5000.0),
                         shape="DISK")
        return Lighting([], hdri_strength=round6(rng.uniform(0.03, 0.12)), camera_light=ring, **world)
    if preset == "window":  # a tall window 1.5-2.5 m to one side, daylight, and the sky around
        azimuth, distance = rng.uniform(0, 2 * math.pi), rng.uniform(1.5, 2.5)
        window = AreaLight((round6(cx + distance * math.cos(azimuth)), round6(cy + distance * math.sin(azimuth)),
                            round6(rng.uniform(1.2, 2.0))), round6(rng.uniform(1.0, 1.6)), round6(rng.uniform(400.0, 900.0)),
                           kelvin(5500.0), shape="RECTANGLE", size_y_m=round6(rng.uniform(1.2, 1.8)),
                           target=(round6(cx), round6(cy), round6(bin_params.floor_z())))
        sky = ("courtyard", "city", "forest")[int(rng.integers(3))]
        return Lighting([window], hdri_strength=round6(rng.uniform(0.2, 0.6)), **{**world, "hdri": sky})
    return Lighting([], hdri_strength=round6(rng.uniform(0.6, 1.5)), **world)  # "hdri": the bundled worlds alone
