"""Training data for segmentation: rendered garden cycles from the twin camera, at model scale.

Each sample is an overhead image of one bed half rendered at the camera's scale (11.6
px/cm), then reduced to the model's scale exactly as inference reduces a camera image
(area averaging for the image, nearest label for the masks).
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from drivers.sim import PX_PER_CM, GardenAppearance, render_overhead
from edge.garden.placement import random_placement
from edge.garden.policy import AnalyticPolicy, PruningSchedule
from edge.garden.sim import GardenSimulator
from edge.garden.state import Placement
from edge.garden.types import load_parameter_set, plant_catalog

CAMERA_PX_PER_CM = PX_PER_CM  # the twin camera's, the paper's scale


@dataclass(frozen=True)
class Sample:
    """An RGB image (uint8, H x W x 3) and its label ids (uint8, H x W) at model scale."""

    image_rgb: np.ndarray
    labels: np.ndarray
    day: int
    cycle: str


def to_model_scale(image_bgr: np.ndarray, labels: np.ndarray | None, src_px_per_cm: float,
                   model_px_per_cm: float) -> tuple[np.ndarray, np.ndarray | None]:
    """Resize an image (area) and its labels (nearest) from camera to model scale."""
    f = model_px_per_cm / src_px_per_cm
    h, w = image_bgr.shape[:2]
    size = (max(1, round(w * f)), max(1, round(h * f)))
    img = cv2.resize(image_bgr, size, interpolation=cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR)
    lab = None if labels is None else cv2.resize(labels, size, interpolation=cv2.INTER_NEAREST)
    return img, lab


def render_cycle(
    placement: Placement,
    seed: int,
    days: Sequence[int],
    model_px_per_cm: float,
    *,
    pruned: bool = False,
    params_name: str = "calibrated",
) -> Iterator[Sample]:
    """Grow one cycle on the simulator and render the requested days."""
    params = load_parameter_set(params_name)
    sim = GardenSimulator(placement, params, seed)
    appearance = GardenAppearance(seed)
    policy, schedule = AnalyticPolicy(), PruningSchedule()
    rng = np.random.default_rng(seed)
    wanted = set(days)
    for _ in range(max(days)):
        sim.step()
        if pruned and schedule.is_prune_day(sim.day):
            for d in policy.decide(sim.state(), sim, rng):
                sim.prune(d.plant_id, rate=d.rate)
            sim.refresh_canopy()
        if sim.day in wanted:
            frame = render_overhead(sim.state(), appearance, day=sim.day,
                                    px_per_cm=CAMERA_PX_PER_CM, seed=seed)
            img, lab = to_model_scale(frame.image_bgr, frame.labels, CAMERA_PX_PER_CM,
                                      model_px_per_cm)
            assert lab is not None
            yield Sample(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), lab, sim.day,
                         f"{placement.name}-s{seed}")


def garden_seeds(cycles: int, seed: int) -> list[int]:
    """The garden (simulator and appearance) seeds `build_dataset` renders."""
    return [seed * 1000 + c for c in range(cycles)]


PHOTO_CYCLE_PREFIX = "photo-"
"""Cycle names of real photos (tools/photo_dataset.py): no twin garden, no garden seed."""


def sample_garden_seeds(samples: Sequence[Sample]) -> list[int]:
    """The garden seeds the rendered samples came from (their cycle names end "-s<seed>"),
    sorted; real photos (cycle "photo-...") have none; ValueError for another sample whose
    name does not say."""
    seeds = set()
    for smp in samples:
        if smp.cycle.startswith(PHOTO_CYCLE_PREFIX):
            continue
        m = re.search(r"-s(\d+)$", smp.cycle)
        if m is None:
            raise ValueError(f"training sample of cycle {smp.cycle!r} does not name its seed")
        seeds.add(int(m.group(1)))
    return sorted(seeds)


def build_dataset(cycles: int, days: Sequence[int], model_px_per_cm: float, seed: int,
                  progress: bool = True) -> list[Sample]:
    """Random protocol placements (two of each type), every other one pruned."""
    rng = np.random.default_rng(seed)
    out: list[Sample] = []
    for c, garden_seed in enumerate(garden_seeds(cycles, seed)):
        placement = random_placement(plant_catalog().names, rng, name=f"train-{seed}-{c}")
        out.extend(render_cycle(placement, garden_seed, days, model_px_per_cm,
                                pruned=c % 2 == 1))
        if progress:
            print(f"  rendered cycle {c + 1}/{cycles} ({len(out)} images)", flush=True)
    return out


def save_samples(samples: Sequence[Sample], path: Path) -> None:
    np.savez_compressed(path, images=np.stack([s.image_rgb for s in samples]),
                        labels=np.stack([s.labels for s in samples]),
                        days=np.array([s.day for s in samples]),
                        cycles=np.array([s.cycle for s in samples]))


def load_samples(path: Path) -> list[Sample]:
    z = np.load(path)
    return [Sample(i, lab, int(d), str(c)) for i, lab, d, c in
            zip(z["images"], z["labels"], z["days"], z["cycles"], strict=True)]


class PatchSampler:
    """Random training patches with shift, rotation, scale (a camera higher or lower by up
    to `scale_range`), colour jitter and leaf overlays."""

    def __init__(self, samples: Sequence[Sample], patch_px: int, rng: np.random.Generator,
                 overlay_prob: float = 0.5, scale_range: tuple[float, float] = (0.8, 1.25)
                 ) -> None:
        self.samples = list(samples)
        self.patch = patch_px
        self.rng = rng
        self.overlay_prob = overlay_prob
        self.scale_range = scale_range
        # prefer patches with plants: sample positions weighted towards labelled pixels
        self.plant_pixels = [np.argwhere(s.labels > 0) for s in self.samples]

    def _crop(self, k: int, angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
        s = self.samples[k]
        h, w = s.labels.shape
        p = self.patch
        pts = self.plant_pixels[k]
        if len(pts) and self.rng.random() < 0.8:
            cy, cx = pts[self.rng.integers(len(pts))]
        else:
            cy, cx = self.rng.integers(h), self.rng.integers(w)
        scale = float(np.exp(self.rng.uniform(*np.log(self.scale_range))))
        m = cv2.getRotationMatrix2D((float(cx), float(cy)), angle_deg, scale)
        m[0, 2] += p / 2 - cx
        m[1, 2] += p / 2 - cy
        img = cv2.warpAffine(s.image_rgb, m, (p, p), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REFLECT)
        lab = cv2.warpAffine(s.labels, m, (p, p), flags=cv2.INTER_NEAREST,
                             borderMode=cv2.BORDER_REFLECT)
        return img, lab

    def _jitter(self, img: np.ndarray) -> np.ndarray:
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV).astype(np.float32)
        hsv[..., 0] = (hsv[..., 0] + self.rng.uniform(-4, 4)) % 180
        hsv[..., 1] *= self.rng.uniform(0.8, 1.2)
        hsv[..., 2] *= self.rng.uniform(0.75, 1.25)
        out = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB)
        noise = self.rng.normal(0, self.rng.uniform(0, 6), out.shape)
        return np.clip(out + noise, 0, 255).astype(np.uint8)

    def patch_pair(self) -> tuple[np.ndarray, np.ndarray]:
        k = int(self.rng.integers(len(self.samples)))
        img, lab = self._crop(k, float(self.rng.uniform(0, 360)))
        if self.rng.random() < self.overlay_prob:
            # leaf overlay: paste the plant pixels of another patch on top (new occlusions)
            o_img, o_lab = self._crop(int(self.rng.integers(len(self.samples))),
                                      float(self.rng.uniform(0, 360)))
            sel = o_lab > 0
            if sel.mean() < 0.5:
                img[sel], lab[sel] = o_img[sel], o_lab[sel]
        if self.rng.random() < 0.5:
            img, lab = img[:, ::-1], lab[:, ::-1]
        return self._jitter(np.ascontiguousarray(img)), np.ascontiguousarray(lab)

    def batch(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        pairs = [self.patch_pair() for _ in range(n)]
        return np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])
