"""The K-Means bounding-disk tracker (seed paper, section V).

The pixels of each type are clustered into as many clusters as there are plants of that
type, initialised at the prior centres (each pixel starts in the cluster of the nearest prior
centre), and each cluster gives one disk: its centroid, and the `radius_quantile` of its
pixels' distances as radius (1.0: the smallest disk holding every pixel), measured from the
prior centre (`radius_about_prior`, default; the centre the disk keeps up to a small daily
step) or from the cluster's centroid (which occlusion pulls away from the plant's stem).

Plain K-Means (cv2.kmeans, `size_aware=False`) splits pixels halfway between centres, which
fails when clusters differ in size (late in the cycle a 40 cm kale next to a 10 cm one). The
default, `size_aware=True`, assigns each pixel to the cluster with the smallest distance over
cluster scale (the scale being sqrt(2) x the cluster's RMS distance, the radius of a uniform
disk with that spread), which makes each cluster's region a disk-like (Apollonius) region
that grows with the plant; the iterations are vectorised over pixels x clusters.

Gating (`gate=True`): a pixel takes part only if it lies within the day's upper radius bound
of some plant of its type (the simulator's maximum), and a cluster only takes pixels within
its own plant's bound, so stray segmentation pixels far from every plant of the type cannot
drag a disk across the bed. Pixels are subsampled evenly to at most `max_samples` per type.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from edge.garden.state import GardenState, Placement
from edge.garden.types import ParameterSet
from edge.tracking.base import DiskTracker, Measurement, SearchBounds, TrackingLimits
from edge.tracking.geometry import window
from edge.tracking.labels import LabelFrame


@dataclass(frozen=True)
class KMeansConfig:
    """Clustering options; scales and distances in cm."""

    size_aware: bool = True
    gate: bool = True
    radius_quantile: float = 0.99
    iterations: int = 12
    min_scale_cm: float = 1.0
    max_samples: int = 40000
    radius_about_prior: bool = True
    min_component_cm2: float = 3.0
    core_radius_cm: float = 2.0

    def __post_init__(self) -> None:
        if not 0.0 < self.radius_quantile <= 1.0:
            raise ValueError(f"radius_quantile must lie in (0, 1], got {self.radius_quantile}")
        if self.iterations < 1 or self.max_samples < 1:
            raise ValueError("iterations and max_samples must be >= 1")


def _type_pixels(frame: LabelFrame, label_id: int, centers: np.ndarray,
                 gates: np.ndarray | None, cores: np.ndarray, min_component_cm2: float
                 ) -> np.ndarray:
    """(x, y) cm of the type's pixel centres, N x 2 float64; with `gates`, only those within
    gates[k] cm of centers[k] for some k. Connected pieces of the type smaller than
    `min_component_cm2` are dropped unless they reach into a core disk (cores[k] cm about
    centers[k]): stray segmentation specks, not leaves of a plant growing outwards."""
    cols = frame.shape[1]
    if gates is None:
        mask = frame.labels == label_id
    else:
        mask = np.zeros(frame.shape, dtype=bool)
        for (cx, cy), g in zip(centers, gates, strict=True):
            w = window(frame, (float(cx), float(cy)), float(g))
            if not w.empty:
                mask[w.rows, w.cols] |= (w.labels == label_id) & (w.dist_cm <= np.float32(g))
    min_px = min_component_cm2 / frame.pixel_area_cm2
    if min_px > 1 and mask.any():
        rr, cc = np.nonzero(np.any(mask, axis=1))[0], np.nonzero(np.any(mask, axis=0))[0]
        box = (slice(rr[0], rr[-1] + 1), slice(cc[0], cc[-1] + 1))
        sub = mask[box]
        n, comp, stats, _ = cv2.connectedComponentsWithStats(sub.view(np.uint8), connectivity=8)
        keep = stats[:, cv2.CC_STAT_AREA] >= min_px
        core = np.zeros(frame.shape, dtype=bool)
        for (cx, cy), r in zip(centers, cores, strict=True):
            w = window(frame, (float(cx), float(cy)), float(r))
            if not w.empty:
                core[w.rows, w.cols] |= w.dist_cm <= np.float32(r)
        keep |= np.bincount(comp[core[box] & sub], minlength=n) > 0
        keep[0] = False
        mask = np.zeros(frame.shape, dtype=bool)
        mask[box] = keep[comp]
    flat = np.flatnonzero(mask)
    return np.stack([(flat % cols + 0.5) / frame.px_per_cm_x,
                     (flat // cols + 0.5) / frame.px_per_cm_y], axis=1)


def _subsample(points: np.ndarray, max_samples: int) -> tuple[np.ndarray, float]:
    n = len(points)
    if n <= max_samples:
        return points, 1.0
    idx = np.linspace(0, n - 1, max_samples).round().astype(np.int64)
    return points[idx], n / max_samples


def _size_aware(points: np.ndarray, centers: np.ndarray, scales: np.ndarray,
                allowed: np.ndarray | None, config: KMeansConfig) -> np.ndarray:
    """Cluster labels (-1: no cluster may take the pixel) by distance over cluster scale."""
    c, s = centers.copy(), scales.copy()
    labels = np.full(len(points), -1, np.int64)
    for _ in range(config.iterations):
        d = np.sqrt(((points[:, None, :] - c[None, :, :]) ** 2).sum(axis=2))
        score = d / s[None, :]
        if allowed is not None:
            score = np.where(allowed, score, np.inf)
        new = np.argmin(score, axis=1)
        new[~np.isfinite(score[np.arange(len(points)), new])] = -1
        if np.array_equal(new, labels):
            break
        labels = new
        for k in range(len(c)):
            pts = points[labels == k]
            if len(pts):
                c[k] = pts.mean(axis=0)
                rms = float(np.sqrt(((pts - c[k]) ** 2).sum(axis=1).mean()))
                s[k] = max(config.min_scale_cm, np.sqrt(2.0) * rms)
    return labels


def _plain(points: np.ndarray, centers: np.ndarray, allowed: np.ndarray | None,
           config: KMeansConfig) -> np.ndarray:
    """Cluster labels by cv2.kmeans started from the nearest prior centre."""
    d = np.sqrt(((points[:, None, :] - centers[None, :, :]) ** 2).sum(axis=2))
    if allowed is not None:
        d = np.where(allowed, d, np.inf)
    init = np.argmin(d, axis=1)
    k = len(centers)
    if len(points) < k or k == 1:
        return init
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, config.iterations, 1e-3)
    best = init.astype(np.int32).reshape(-1, 1)
    _, labels, _ = cv2.kmeans(points.astype(np.float32), k, best, criteria, 1,
                              cv2.KMEANS_USE_INITIAL_LABELS)
    return labels.ravel().astype(np.int64)


def kmeans_measure(frame: LabelFrame, prior: GardenState, bounds: SearchBounds,
                   label_ids: dict[str, int], config: KMeansConfig) -> dict[str, Measurement]:
    """Cluster each type's pixels into one cluster per plant of the type; one disk each.

    Only the plants in `label_ids` (plant id -> label id) are measured."""
    by_type: dict[int, list[str]] = {}
    for p in prior.plants:
        if p.id in label_ids:
            by_type.setdefault(label_ids[p.id], []).append(p.id)
    out: dict[str, Measurement] = {}
    for label_id, ids in by_type.items():
        centers = np.array([prior.disks[i].center_cm for i in ids], np.float64)
        gates = np.array([bounds.upper_cm[i] for i in ids], np.float64)
        cores = np.array([max(config.core_radius_cm, prior.disks[i].radius_cm) for i in ids])
        points = _type_pixels(frame, label_id, centers, gates if config.gate else None, cores,
                              config.min_component_cm2)
        points, weight = _subsample(points, config.max_samples)
        if len(points) == 0:
            out.update({i: Measurement(0.0, None, 0.0) for i in ids})
            continue
        allowed = None
        if config.gate:
            d0 = np.sqrt(((points[:, None, :] - centers[None, :, :]) ** 2).sum(axis=2))
            allowed = d0 <= gates[None, :]
        if config.size_aware:
            scales = np.array([max(config.min_scale_cm, prior.disks[i].radius_cm) for i in ids])
            labels = _size_aware(points, centers, scales, allowed, config)
        else:
            labels = _plain(points, centers, allowed, config)
        for k, pid in enumerate(ids):
            pts = points[labels == k]
            if len(pts) == 0:
                out[pid] = Measurement(0.0, None, 0.0)
                continue
            c = pts.mean(axis=0)
            about = centers[k] if config.radius_about_prior else c
            dist = np.sqrt(((pts - about) ** 2).sum(axis=1))
            radius = float(np.quantile(dist, config.radius_quantile))
            out[pid] = Measurement(radius, (float(c[0]), float(c[1])), len(pts) * weight)
    return out


class KMeansTracker(DiskTracker):
    """One cluster per plant of each type, started at the prior centres."""

    name = "kmeans"

    def __init__(self, placement: Placement, params: ParameterSet | None = None,
                 limits: TrackingLimits | None = None,
                 config: KMeansConfig | None = None) -> None:
        self.config = config if config is not None else KMeansConfig()
        super().__init__(placement, params, limits)

    def measure(self, frame: LabelFrame, prior: GardenState,
                bounds: SearchBounds) -> dict[str, Measurement]:
        return kmeans_measure(frame, prior, bounds, self.label_ids, self.config)
