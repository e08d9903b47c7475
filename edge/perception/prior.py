"""The paper's location prior: O(x, y, i) = alpha (2 - r / R_k) inside plant k of type i, else 1.

R_k is the largest radius plant k can have today: the simulator's one-day prediction with
ample water from the previous day's disks, plus a margin, at least a floor for seedlings
and at most the type's maximum radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.garden.sim import predict_next_day
from edge.garden.state import GardenState
from edge.garden.types import ParameterSet, plant_catalog

ALPHA = 5.0


@dataclass(frozen=True)
class PriorDisk:
    """One plant's prior: its type's label id, centre (cm) and prior radius R_k (cm)."""

    label_id: int
    center_cm: tuple[float, float]
    radius_cm: float


@dataclass(frozen=True)
class LocationPrior:
    """Multiplicative factors per class for a bed; `alpha` as in the paper (5)."""

    disks: tuple[PriorDisk, ...]
    alpha: float = ALPHA

    @classmethod
    def from_state(cls, previous: GardenState, params: ParameterSet, *, margin_cm: float = 2.0,
                   min_radius_cm: float = 4.0, alpha: float = ALPHA) -> LocationPrior:
        """The prior for the day after `previous` (seed placement + yesterday's disks)."""
        nxt = predict_next_day(previous, params)
        catalog = plant_catalog()
        disks = []
        for p in previous.plants:
            if nxt.stages[p.id].value == "dead":
                continue
            r_type = params.growth(p.type).max_radius_cm[0]
            r = nxt.disks[p.id].radius_cm + margin_cm
            disks.append(PriorDisk(catalog.label_id(p.type), nxt.disks[p.id].center_cm,
                                   float(min(max(r, min_radius_cm), max(r_type, min_radius_cm)))))
        return cls(tuple(disks), alpha)

    def factors(self, n_classes: int, rows: tuple[int, int], width_px: int,
                px_per_cm: tuple[float, float]) -> np.ndarray:
        """O for image rows [r0, r1) of a bed image: (n_classes, r1 - r0, width) float32."""
        r0, r1 = rows
        sx, sy = px_per_cm
        out = np.ones((n_classes, r1 - r0, width_px), np.float32)
        for d in self.disks:
            cx, cy, rad = d.center_cm[0] * sx, d.center_cm[1] * sy, d.radius_cm
            y0, y1 = max(r0, math.floor(cy - rad * sy)), min(r1, math.ceil(cy + rad * sy) + 1)
            x0, x1 = max(0, math.floor(cx - rad * sx)), min(width_px, math.ceil(cx + rad * sx) + 1)
            if y0 >= y1 or x0 >= x1:
                continue
            yy, xx = np.ogrid[y0:y1, x0:x1]
            r_cm = np.hypot((xx + 0.5 - cx) / sx, (yy + 0.5 - cy) / sy)
            o = np.where(r_cm <= rad, self.alpha * (2.0 - r_cm / rad), 1.0).astype(np.float32)
            view = out[d.label_id, y0 - r0: y1 - r0, x0:x1]
            np.maximum(view, o, out=view)
        return out
