"""Coverage and diversity exactly as the seed paper defines them (section III).

c_i(t): the fraction of the bed's area whose canopy (the tallest plant over a cell) is of
type i; c(t) = sum_i c_i(t). v_i = c_i (R / R_i)^2 with R_i the type's r_max (Table II) and
R their mean over the garden's types; d(t) = H(v / sum v) / ln(number of types), natural log,
so 0 <= d <= 1.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from edge.garden.state import GardenState
from edge.garden.types import plant_catalog


@dataclass(frozen=True)
class GardenMetrics:
    """Coverage (fraction of bed), per-type coverage c_i, normalised v_i, diversity 0..1."""

    coverage: float
    per_type: Mapping[str, float]
    normalised: Mapping[str, float]
    diversity: float

    def to_dict(self) -> dict[str, object]:
        return {
            "coverage": self.coverage,
            "diversity": self.diversity,
            "per_type_coverage": dict(self.per_type),
            "normalised_coverage": dict(self.normalised),
        }


def normalised_entropy(values: Sequence[float]) -> float:
    """H(v / sum v) / ln(len(v)) with natural log; 0 when v sums to 0 or has one entry."""
    v = np.asarray(values, dtype=np.float64)
    if v.size < 2 or v.sum() <= 0:
        return 0.0
    p = v / v.sum()
    p = p[p > 0]
    # max: one type alone gives -0.0, which a report would print as "-0.0"
    return max(0.0, float(-(p * np.log(p)).sum() / math.log(v.size)))


def metrics_from_type_coverage(per_type: Mapping[str, float], coverage: float) -> GardenMetrics:
    """Normalised coverage and diversity from c_i over the types given (the garden's types)."""
    catalog = plant_catalog()
    r_max = {n: catalog.get(n).r_max_cm for n in per_type}
    mean_r = float(np.mean(list(r_max.values()))) if r_max else 0.0
    normalised = {n: c * (mean_r / r_max[n]) ** 2 for n, c in per_type.items()}
    return GardenMetrics(coverage, dict(per_type), normalised,
                         normalised_entropy(list(normalised.values())))


def metrics_from_labels(label_map: np.ndarray, type_names: Sequence[str]) -> GardenMetrics:
    """Metrics of a label map (0 background, catalog index + 1 per type) over the given types."""
    if label_map.ndim != 2 or label_map.size == 0:
        raise ValueError(f"a label map must be a non-empty 2-D array, got shape {label_map.shape}")
    catalog = plant_catalog()
    counts = np.bincount(label_map.ravel().astype(np.int64), minlength=len(catalog.types) + 1)
    total = float(label_map.size)
    per_type = {n: counts[catalog.label_id(n)] / total for n in type_names}
    canopy = total - counts[0]
    return metrics_from_type_coverage(per_type, canopy / total)


def owner_map(state: GardenState, px_per_cm: float = 1.0) -> np.ndarray:
    """Plant index + 1 (0: soil) of the tallest visible plant over each cell of the bed.

    The grid has round(height * px_per_cm) rows (y) and round(width * px_per_cm) columns (x);
    cell (row, col) is centred at ((col + 0.5) / px_per_cm, (row + 0.5) / px_per_cm) cm.
    """
    bed = state.placement.bed
    rows, cols = round(bed.height_cm * px_per_cm), round(bed.width_cm * px_per_cm)
    owner = np.zeros((rows, cols), dtype=np.int32)
    plants = [
        (state.height_cm(p.id), i, state.disks[p.id])
        for i, p in enumerate(state.plants)
        if state.stages[p.id].visible and state.disks[p.id].radius_cm > 0
    ]
    for _, i, disk in sorted(plants, key=lambda t: (t[0], t[2].radius_cm)):  # tallest painted last
        cx, cy = disk.center_cm[0] * px_per_cm, disk.center_cm[1] * px_per_cm
        r = disk.radius_cm * px_per_cm
        c0, c1 = max(0, math.floor(cx - r)), min(cols, math.ceil(cx + r) + 1)
        r0, r1 = max(0, math.floor(cy - r)), min(rows, math.ceil(cy + r) + 1)
        if c0 >= c1 or r0 >= r1:
            continue
        yy, xx = np.ogrid[r0:r1, c0:c1]
        inside = (xx + 0.5 - cx) ** 2 + (yy + 0.5 - cy) ** 2 <= r * r
        owner[r0:r1, c0:c1][inside] = i + 1
    return owner


def label_map_from_state(state: GardenState, px_per_cm: float = 1.0) -> np.ndarray:
    """Type label ids (catalog index + 1, 0 soil) of the canopy rasterised from the disks."""
    catalog = plant_catalog()
    lut = np.array([0] + [catalog.label_id(p.type) for p in state.plants], dtype=np.uint8)
    return lut[owner_map(state, px_per_cm)]


def metrics_from_state(state: GardenState, px_per_cm: float = 1.0) -> GardenMetrics:
    """Metrics of a garden state's disks, the tallest plant owning each cell."""
    return metrics_from_labels(label_map_from_state(state, px_per_cm), state.placement.type_names)
