"""Prune-point data: source crops of lone rendered plants with leaf-centre heatmaps, and
target crops of plants in rendered gardens (their leaf labels are never used to train)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drivers.sim import PX_PER_CM, GardenAppearance, render_overhead
from edge.garden.placement import random_placement
from edge.garden.sim import GardenSimulator
from edge.garden.state import Bed, Disk, GardenState, Placement, Plant, Stage
from edge.garden.types import load_parameter_set, plant_catalog
from edge.perception.prunepoints import CROP_RADII, PlantCrop, plant_crop
from tools.heldout import is_reserved

SOURCE_TYPES = ("borage", "kale", "swiss_chard", "green_lettuce", "red_lettuce", "radicchio")
CAMERA_PX_PER_CM = PX_PER_CM  # the twin camera's, the paper's scale


@dataclass(frozen=True)
class CropSample:
    """A plant crop, its leaf centres in crop px (truth), and where it came from."""

    crop: PlantCrop
    leaf_px: list[tuple[float, float]]
    center_cm: tuple[float, float]
    radius_cm: float
    plant_id: str
    instance_ok: np.ndarray  # bool crop mask: this plant's own pixels (instance truth)
    any_plant: np.ndarray  # bool crop mask: any plant's pixels (instance truth)
    day: int = 0  # the garden day rendered

    @property
    def plant_type(self) -> str:
        return self.plant_id.rsplit("_", 1)[0]


def gaussian_heatmap(points_px: Sequence[tuple[float, float]], size: int,
                     sigma_px: float) -> np.ndarray:
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    out = np.zeros((size, size), np.float32)
    for cx, cy in points_px:
        out = np.maximum(out, np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * sigma_px**2)))
    return out


def _crop_samples(frame, state: GardenState, crop_px: int, min_radius_cm: float,
                  only: str | None = None) -> list[CropSample]:
    cat = plant_catalog()
    out = []
    for p in state.plants:
        d = state.disks[p.id]
        if (only and p.id != only) or not state.stages[p.id].visible or d.radius_cm < min_radius_cm:
            continue
        crop = plant_crop(frame.image_bgr, frame.labels, (frame.px_per_cm_x, frame.px_per_cm_y),
                          d, cat.label_id(p.type), crop_px)
        scale = (frame.px_per_cm_x, frame.px_per_cm_y)
        own = (frame.instances == frame.instance_id(p.id)).astype(np.uint8)
        inst = plant_crop(frame.image_bgr, own, scale, d, 1, crop_px).mask
        anyp = plant_crop(frame.image_bgr, (frame.instances > 0).astype(np.uint8), scale, d, 1,
                          crop_px).mask
        leaves = [crop.cm_to_px(*leaf.center_cm) for leaf in frame.leaves[p.id] if leaf.visible
                  and math.dist(leaf.center_cm, d.center_cm) <= d.radius_cm]
        out.append(CropSample(crop, leaves, d.center_cm, d.radius_cm, p.id, inst, anyp,
                              state.day))
    return out


def lone_plant_looks_seed(rng: np.random.Generator) -> int:
    """A random appearance seed for a lone plant, never a reserved one (`tools.heldout`
    `is_reserved`: such a draw is drawn again, so every other draw stays as it was)."""
    while True:
        seed = int(rng.integers(1 << 30))
        if not is_reserved(seed):
            return seed


def source_samples(count: int, crop_px: int, rng: np.random.Generator) -> list[CropSample]:
    """Lone plants of rosette-like types on soil, radius 6..30 cm, with their leaf centres."""
    out = []
    for i in range(count):
        t = SOURCE_TYPES[i % len(SOURCE_TYPES)]
        r = float(rng.uniform(6, 30))
        side = 2 * CROP_RADII * r + 4
        c = (side / 2, side / 2)
        placement = Placement(Bed(side, side), (Plant("p", t, c),), "source")
        state = GardenState(40, placement, {"p": Disk(c, r)}, {"p": Stage.GROWTH},
                            {"p": 0.4 * r})
        px_per_cm = max(2.0, 2 * crop_px / (2 * CROP_RADII * r))
        frame = render_overhead(state, GardenAppearance(lone_plant_looks_seed(rng)),
                                px_per_cm=px_per_cm, day=int(rng.integers(20, 60)))
        out.extend(_crop_samples(frame, state, crop_px, 0.0))
    return out


def garden_seeds(cycles: int, seed: int) -> list[int]:
    """The garden (simulator and appearance) seeds `garden_samples` renders."""
    return [seed * 100 + c for c in range(cycles)]


def garden_samples(cycles: int, days: Sequence[int], crop_px: int, seed: int,
                   min_radius_cm: float = 5.0) -> list[CropSample]:
    """Crops of every plant in rendered garden days (calibrated simulator, random layouts)."""
    rng = np.random.default_rng(seed)
    gardens = [(random_placement(plant_catalog().names, rng, name=f"pp-{seed}-{c}"), s)
               for c, s in enumerate(garden_seeds(cycles, seed))]
    return samples_of_gardens(gardens, days, crop_px, min_radius_cm)


def samples_of_gardens(gardens: Sequence[tuple[Placement, int]], days: Sequence[int],
                       crop_px: int, min_radius_cm: float = 5.0) -> list[CropSample]:
    """Crops of every plant of at least `min_radius_cm` in each (placement, seed) garden
    on `days`, grown by the calibrated simulator and rendered by the twin camera."""
    params = load_parameter_set("calibrated")
    out = []
    for placement, garden_seed in gardens:
        sim = GardenSimulator(placement, params, garden_seed)
        appearance = GardenAppearance(garden_seed)
        for _ in range(max(days)):
            sim.step()
            if sim.day in days:
                state = sim.state()
                frame = render_overhead(state, appearance, day=sim.day,
                                        px_per_cm=CAMERA_PX_PER_CM)
                out.extend(_crop_samples(frame, state, crop_px, min_radius_cm))
    return out
