"""The BFS bounding-disk tracker (seed paper, section V), vectorised with ring masks.

The research code walked outwards from the plant's centre pixel by pixel in Python. Here the
same search is one pass over the plant's window: every pixel's distance (cm) from the prior
centre, binned into rings of `ring_width_cm` from the day's lower radius bound outwards;
np.bincount gives each ring's pixel count and plant-type count at once. The radius is the
inner edge of the first ring in which fewer than `stop_fraction` (10 %) of the newly reached
pixels are of the plant's type, or the upper bound (the simulator's maximum) if none is.

Pixels of other plant types count as unknown by default (`occluder_weight` 0): a taller
neighbour lying over the plant is no evidence that the plant ends there. The paper's rule,
where every newly reached pixel counts (`occluder_weight` 1), stops at the first occluded ring
and shrinks half-covered plants: on the rendered 60-day cycle (tools/eval_tracking.py) it
scores a mean circle IoU of 0.691 against the true disks, the default 0.734.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.garden.state import GardenState, Placement
from edge.garden.types import ParameterSet
from edge.tracking.base import DiskTracker, Measurement, SearchBounds, TrackingLimits
from edge.tracking.geometry import window
from edge.tracking.labels import LabelFrame


@dataclass(frozen=True)
class BFSConfig:
    """The outward search: ring width (cm; at least one pixel), the stop fraction (0..1), and
    how much a pixel of another plant type counts among the newly reached pixels (1: as in
    the paper, every pixel counts; 0: pixels of other types are taken as hiding the plant and
    only the plant's and soil pixels count; a ring of nothing but other types then stops)."""

    ring_width_cm: float = 0.5
    stop_fraction: float = 0.10
    occluder_weight: float = 0.0

    def __post_init__(self) -> None:
        if not self.ring_width_cm > 0:
            raise ValueError(f"ring_width_cm must be > 0, got {self.ring_width_cm}")
        if not 0.0 <= self.occluder_weight <= 1.0:
            raise ValueError(f"occluder_weight must lie in 0..1, got {self.occluder_weight}")
        if not 0.0 < self.stop_fraction < 1.0:
            raise ValueError(f"stop_fraction must lie in (0, 1), got {self.stop_fraction}")


def bfs_measure(frame: LabelFrame, prior: GardenState, bounds: SearchBounds,
                label_ids: dict[str, int], config: BFSConfig) -> dict[str, Measurement]:
    """Search outwards from each plant's prior centre between its lower and upper radius.

    Only the plants in `label_ids` (plant id -> label id) are measured."""
    ring_cm = max(config.ring_width_cm, 1.0 / min(frame.px_per_cm_x, frame.px_per_cm_y))
    out: dict[str, Measurement] = {}
    for p in prior.plants:
        if p.id not in label_ids:
            continue
        center = prior.disks[p.id].center_cm
        lo, up = bounds.lower_cm[p.id], bounds.upper_cm[p.id]
        w = window(frame, center, up)
        if w.empty:
            out[p.id] = Measurement(0.0, None, 0.0)
            continue
        d = w.dist_cm
        own = w.labels == label_ids[p.id]
        inside = d < np.float32(up)
        visible = int(np.count_nonzero(own & inside))
        if visible == 0:
            out[p.id] = Measurement(0.0, None, 0.0)
            continue
        n_rings = max(1, math.ceil((up - lo) / ring_cm))
        sel = inside & (d >= np.float32(lo))
        ring = ((d[sel] - np.float32(lo)) * np.float32(1.0 / ring_cm)).astype(np.int32)
        np.minimum(ring, n_rings - 1, out=ring)
        labels_sel = w.labels[sel]
        own_sel = own[sel]
        hits = np.bincount(ring, weights=own_sel, minlength=n_rings)
        if config.occluder_weight < 1.0:
            other = (labels_sel != 0) & ~own_sel
            weights = np.where(other, np.float32(config.occluder_weight), np.float32(1.0))
            total = np.bincount(ring, weights=weights, minlength=n_rings)
        else:
            total = np.bincount(ring, minlength=n_rings).astype(np.float64)
        stop = (total <= 0) | (hits < config.stop_fraction * total)
        k = int(np.argmax(stop)) if stop.any() else n_rings
        radius = min(up, lo + k * ring_cm)
        found = own & (d <= np.float32(radius))
        n_found = int(np.count_nonzero(found))
        centroid = None
        if n_found:
            xs = np.broadcast_to(w.x_cm, d.shape)[found]
            ys = np.broadcast_to(w.y_cm, d.shape)[found]
            centroid = (float(xs.mean()), float(ys.mean()))
        out[p.id] = Measurement(float(radius), centroid, float(visible))
    return out


class BFSTracker(DiskTracker):
    """Seeds at radius 0; each day the ring search inside the simulator's bounds."""

    name = "bfs"

    def __init__(self, placement: Placement, params: ParameterSet | None = None,
                 limits: TrackingLimits | None = None, config: BFSConfig | None = None) -> None:
        self.config = config if config is not None else BFSConfig()
        super().__init__(placement, params, limits)

    def measure(self, frame: LabelFrame, prior: GardenState,
                bounds: SearchBounds) -> dict[str, Measurement]:
        return bfs_measure(frame, prior, bounds, self.label_ids, self.config)
