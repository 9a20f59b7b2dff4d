"""The colour camera's sensor (docs/labels.md, "Colour sensor"): what a machine-vision camera adds
to the exposed light before it is quantised to 8 bits.

Order as in the camera: the lens darkens the corners (vignetting), the pixels count photo-electrons
(shot noise, Poisson) up to their full well, the read-out adds Gaussian noise, and the white balance
gains (with their error) are applied to the digitised signal. Linear 1.0 is the clipping level, so
the full well is reached where the noiseless image would clip.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from generator.schema import Section


class RgbSensorConfig(Section):
    """The colour camera's lens and sensor (docs/labels.md, "Lens distortion"); defaults of the noise
    after a Sony Pregius-class machine-vision sensor."""

    distortion: tuple[float, float, float, float, float] = Field(
        (0.0, 0.0, 0.0, 0.0, 0.0), description="Brown-Conrady coefficients k1 k2 p1 p2 k3 (OpenCV order); every "
                                               "label is distorted with them")
    noise: bool = Field(False, description="shot and read noise in linear light before quantisation")
    full_well_e: float = Field(10500.0, gt=0, le=1e7, description="electrons at the clipping level (shot noise: "
                                                                  "Poisson in electrons)")
    read_noise_e: float = Field(2.5, ge=0, le=1000, description="Gaussian read noise sigma in electrons")
    vignetting: float = Field(0.0, ge=0, lt=1, description="light lost in the image corners (cos^4-like fall-off "
                                                           "scaled to this share at the corner); 0 = off")
    white_balance_error: float = Field(0.0, ge=0, lt=1, description="per image, red and blue gains off by up to "
                                                                    "this share; 0 = off")

    @property
    def ideal(self) -> bool:
        """True when the sensor adds nothing to the exposed light (the default)."""
        return not (self.noise or self.vignetting or self.white_balance_error)


def vignetting_gain(height: int, width: int, K: np.ndarray, share_lost_in_corner: float) -> np.ndarray:
    """(H, W) relative illumination: the cos^4 law of the ray angle, rescaled so that the farthest image
    corner keeps 1 - ``share_lost_in_corner``."""
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    tan2 = ((u - K[0, 2]) / K[0, 0]) ** 2 + ((v - K[1, 2]) / K[1, 1]) ** 2
    cos4 = 1.0 / (1.0 + tan2) ** 2
    corner = cos4.min()
    if corner >= 1.0:
        return np.ones_like(cos4)
    return 1.0 - share_lost_in_corner * (1.0 - cos4) / (1.0 - corner)


def white_balance_gains(cfg: RgbSensorConfig, rng: np.random.Generator) -> np.ndarray:
    """Per-channel gains of one image: red and blue off by up to ``white_balance_error``, green exact."""
    red, blue = rng.uniform(-cfg.white_balance_error, cfg.white_balance_error, 2)
    return np.array([1.0 + red, 1.0, 1.0 + blue])


def sensor_image(linear: np.ndarray, K: np.ndarray, cfg: RgbSensorConfig, rng: np.random.Generator) -> np.ndarray:
    """Exposed linear RGB (H, W, 3) as the sensor reads it out, still linear (1.0 = full well)."""
    signal = np.clip(linear, 0.0, None).astype(np.float64)
    if cfg.vignetting:
        signal = signal * vignetting_gain(*signal.shape[:2], K, cfg.vignetting)[..., None]
    if cfg.noise:
        electrons = rng.poisson(signal * cfg.full_well_e).astype(np.float64)
        electrons = np.minimum(electrons, cfg.full_well_e)  # the well is full: more light is lost
        electrons += rng.normal(0.0, cfg.read_noise_e, electrons.shape)
        signal = electrons / cfg.full_well_e
    if cfg.white_balance_error:
        signal = signal * white_balance_gains(cfg, rng)
    return signal.astype(np.float32)

