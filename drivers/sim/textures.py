"""Soil and leaf textures (made once per seed and image size) and per-day lighting.

Textures are numpy-vectorised: random fields at several scales (given in cm, so a texture
looks the same at any resolution) resized up with cubic interpolation and summed, plus clods
and pebbles drawn as small ellipses. Lighting per day is a gain, a colour tint, a soil
brightness (moisture) and a smooth illumination field across the bed, with a sun direction,
elevation and shadow strength, all drawn from (seed, day).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

SOIL_RGB = (98, 76, 57)
PEBBLE_RGB = (150, 140, 128)


def noise_field(
    rng: np.random.Generator, rows: int, cols: int, cell_px: tuple[float, float]
) -> np.ndarray:
    """Smooth random field (float32, mean about 0, sd about 1) with features about `cell_px`
    (x, y) pixels wide: normal noise on a coarse grid, resized up with cubic interpolation."""
    cx, cy = max(1.0, cell_px[0]), max(1.0, cell_px[1])
    gw, gh = math.ceil(cols / cx) + 3, math.ceil(rows / cy) + 3
    coarse = rng.standard_normal((gh, gw), dtype=np.float32)
    if cx <= 1.0 and cy <= 1.0:
        return np.ascontiguousarray(coarse[:rows, :cols])
    # one coarse cell becomes cell_px pixels; crop away the borders of the resized grid
    big = cv2.resize(coarse, (round(gw * cx), round(gh * cy)), interpolation=cv2.INTER_CUBIC)
    ox, oy = round(cx), round(cy)
    out = big[oy : oy + rows, ox : ox + cols]
    sd = float(out.std())
    return (out / sd if sd > 0 else out).astype(np.float32)


@dataclass(frozen=True)
class Textures:
    """Soil colour (float32 BGR, 0..255, rows x cols x 3) and leaf shading noise (float32,
    sd about 1, rows x cols) for one seed and image size."""

    soil_bgr: np.ndarray
    leaf_noise: np.ndarray


@lru_cache(maxsize=3)
def textures(seed: int, rows: int, cols: int, px_per_cm_x: float, px_per_cm_y: float) -> Textures:
    """The soil and leaf textures of an image (cached: made once per seed and size).

    Soil: moisture patches (~25 cm), crumbs (~4 cm and ~0.8 cm), grain (per pixel), clods
    (0.2-0.8 cm) and a few pebbles. Leaf noise: ~0.5 cm and ~0.15 cm features.
    """
    rng = np.random.default_rng([seed, 0x50_11])
    s = (px_per_cm_x, px_per_cm_y)

    def cells(cm: float) -> tuple[float, float]:
        return (cm * s[0], cm * s[1])

    moist = noise_field(rng, rows, cols, cells(25.0))
    bright = (0.10 * noise_field(rng, rows, cols, cells(4.0))
              + 0.08 * noise_field(rng, rows, cols, cells(0.8))
              + 0.06 * rng.standard_normal((rows, cols), dtype=np.float32))
    bright += 0.07 * moist
    # clods (lighter or darker crumbs) and pebbles, drawn into the brightness field
    area_cm2 = rows * cols / (s[0] * s[1])
    n_clods = int(area_cm2 * 0.35)
    xs = rng.uniform(0, cols, n_clods)
    ys = rng.uniform(0, rows, n_clods)
    sizes = rng.uniform(0.1, 0.4, n_clods)
    tones = rng.normal(0, 0.12, n_clods)
    angles = rng.uniform(0, 180, n_clods)
    for x, y, r, tone, ang in zip(xs, ys, sizes, tones, angles, strict=True):
        axes = (max(1, round(r * s[0])), max(1, round(0.7 * r * s[1])))
        cv2.ellipse(bright, (int(x), int(y)), axes, float(ang), 0, 360, float(tone), -1)
    soil = np.empty((rows, cols, 3), np.float32)
    base = SOIL_RGB[::-1]
    # moisture: wetter soil is darker and a little redder
    for ch in range(3):
        tint = 1.0 + (0.03 if ch == 2 else -0.02) * moist
        soil[:, :, ch] = base[ch] * (1.0 + bright) * tint
    n_pebbles = int(area_cm2 * 0.01)
    for _ in range(n_pebbles):
        x, y = int(rng.uniform(0, cols)), int(rng.uniform(0, rows))
        r_cm = float(rng.uniform(0.2, 0.6))
        shade = float(rng.uniform(0.75, 1.15))
        colour = tuple(float(c * shade) for c in PEBBLE_RGB[::-1])
        axes = (max(1, round(r_cm * s[0])), max(1, round(r_cm * rng.uniform(0.6, 1.0) * s[1])))
        cv2.ellipse(soil, (x, y), axes, float(rng.uniform(0, 180)), 0, 360, colour, -1,
                    lineType=cv2.LINE_AA)
    np.clip(soil, 0, 255, out=soil)
    leaf = (0.6 * noise_field(rng, rows, cols, cells(0.5))
            + 0.4 * noise_field(rng, rows, cols, cells(0.15)))
    leaf /= max(float(leaf.std()), 1e-6)
    np.clip(leaf, -2.5, 2.5, out=leaf)
    soil.setflags(write=False)
    leaf.setflags(write=False)
    return Textures(soil, leaf)


@dataclass(frozen=True)
class DayLighting:
    """The light of one day's image.

    `gain` scales everything; `tint_bgr` scales each channel (white balance); `soil_gain`
    scales the soil only (moisture); the illumination field varies by up to `field_amp`
    across the bed; the sun shines from `sun_azimuth_deg` (bed frame, from +x towards +y)
    at `sun_elevation_deg` and shadows darken by up to `shadow_strength` (0..1).
    """

    day: int
    gain: float
    tint_bgr: tuple[float, float, float]
    soil_gain: float
    field_amp: float
    sun_azimuth_deg: float
    sun_elevation_deg: float
    shadow_strength: float
    field_seed: int

    @classmethod
    def for_day(cls, seed: int, day: int, stream: int = 0) -> DayLighting:
        """The lighting of a day, drawn from (seed, day): the same inputs give the same light.
        Another `stream` gives another time of the same day (0: the overhead image's)."""
        key = [seed, max(0, day), 0x11_6E7] + ([stream] if stream else [])
        rng = np.random.default_rng(key)
        overcast = float(rng.uniform(0, 1))
        return cls(
            day=day,
            gain=float(np.clip(rng.normal(1.0, 0.1), 0.75, 1.25)),
            tint_bgr=tuple(float(1 + rng.normal(0, 0.04)) for _ in range(3)),  # type: ignore[arg-type]
            soil_gain=float(rng.uniform(0.85, 1.1)),
            field_amp=float(rng.uniform(0.03, 0.15)),
            sun_azimuth_deg=float(180 + rng.normal(0, 20)),  # evening: sun in the west (-x)
            sun_elevation_deg=float(rng.uniform(25, 50)),
            shadow_strength=float(0.15 + 0.4 * (1 - overcast)),
            field_seed=int(rng.integers(2**31)),
        )

    @classmethod
    def neutral(cls, day: int = 0) -> DayLighting:
        """Flat white light with no shadows (for tests and clean training targets)."""
        return cls(day, 1.0, (1.0, 1.0, 1.0), 1.0, 0.0, 180.0, 45.0, 0.0, 0)

    def field(self, rows: int, cols: int) -> np.ndarray:
        """Illumination multiplier (float32, about 1) on a rows x cols grid: a linear ramp in a
        random direction and soft cloud patches, scaled to +-field_amp."""
        if self.field_amp == 0:
            return np.ones((rows, cols), np.float32)
        rng = np.random.default_rng(self.field_seed)
        ang = rng.uniform(0, 2 * math.pi)
        yy, xx = np.mgrid[0:rows, 0:cols].astype(np.float32)
        ramp = (math.cos(ang) * (xx / max(cols - 1, 1) - 0.5)
                + math.sin(ang) * (yy / max(rows - 1, 1) - 0.5))
        clouds = noise_field(rng, rows, cols, (max(cols, rows) / 3.0,) * 2)
        f = 0.6 * ramp + 0.4 * np.tanh(0.5 * clouds)
        return (1.0 + self.field_amp * f / max(float(np.abs(f).max()), 1e-6)).astype(np.float32)
