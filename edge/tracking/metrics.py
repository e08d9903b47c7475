"""Tracking metrics exactly as the seed paper defines them (section V), and circle IoU.

Per plant type i and day, on the label map: P_t is the number of pixels of type i, P_i the
number of those inside at least one of the type's disks, P_c the area (pixels) of the union
of the type's disks, rasterised on the same pixel grid (so clipped to the image):
    ACU = P_i / P_c        (average circle utility)
    PPI = P_i / P_t        (percentage of pixels included, as a fraction 0..1)
ACU is NaN for a type with no disk of radius > 0, PPI for a type with no pixels.
Circle IoU compares a plant's disk with its reference disk analytically (cm^2).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from edge.garden.state import Disk, GardenState
from edge.garden.types import plant_catalog
from edge.tracking.geometry import circle_iou, disk_union_mask
from edge.tracking.labels import LabelFrame


@dataclass(frozen=True)
class DiskScores:
    """One type on one day: ACU and PPI (0..1, NaN when undefined) and the mean circle IoU of
    its plants against their reference disks (NaN when no plant has a disk in either)."""

    acu: float
    ppi: float
    iou: float


def acu_ppi(frame: LabelFrame, garden: GardenState) -> dict[str, tuple[float, float]]:
    """(ACU, PPI) per type present in the garden's placement, from its disks."""
    catalog = plant_catalog()
    out: dict[str, tuple[float, float]] = {}
    for name in garden.placement.type_names:
        label_id = catalog.label_id(name)
        disks = [garden.disks[p.id] for p in garden.plants
                 if p.type == name and garden.disks[p.id].radius_cm > 0]
        own = frame.labels == label_id
        p_t = int(np.count_nonzero(own))
        union = disk_union_mask(frame, disks)
        p_c = int(np.count_nonzero(union))
        p_i = int(np.count_nonzero(own & union))
        out[name] = (p_i / p_c if p_c else math.nan, p_i / p_t if p_t else math.nan)
    return out


def disk_ious(garden: GardenState, reference: Mapping[str, Disk]) -> dict[str, float]:
    """Circle IoU of each plant's disk with its reference disk (NaN: both radius 0)."""
    return {p.id: circle_iou(garden.disks[p.id], reference[p.id]) for p in garden.plants}


def score_day(frame: LabelFrame, garden: GardenState,
              reference: Mapping[str, Disk] | None = None) -> dict[str, DiskScores]:
    """ACU, PPI and (with reference disks) mean circle IoU per type for one day."""
    metrics = acu_ppi(frame, garden)
    ious = disk_ious(garden, reference) if reference is not None else {}
    out = {}
    for name, (acu, ppi) in metrics.items():
        vals = [ious[p.id] for p in garden.plants if p.type == name and p.id in ious]
        vals = [v for v in vals if not math.isnan(v)]
        out[name] = DiskScores(acu, ppi, float(np.mean(vals)) if vals else math.nan)
    return out
