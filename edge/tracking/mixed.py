"""The mixed tracker (seed paper, section V): K-Means for large plants and early, less
occluded days, BFS for dense, small plants; both measured from one shared prior each day.

The rule (MixedRule) is configurable; its defaults are chosen from tools/eval_tracking.py
on the twin (see MixedRule).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from edge.garden.state import Disk, Placement
from edge.garden.types import ParameterSet, plant_catalog
from edge.tracking.base import DiskTracker, Measurement, SearchBounds, TrackingLimits, other_cover
from edge.tracking.bfs import BFSConfig, bfs_measure
from edge.tracking.kmeans import KMeansConfig, kmeans_measure
from edge.tracking.labels import LabelFrame
from edge.tracking.state import TrackedState


@dataclass(frozen=True)
class MixedRule:
    """When a plant's disk comes from K-Means rather than BFS (cm, days, fraction 0..1).

    K-Means for every plant up to `kmeans_until_day` (early days: little occlusion, clusters
    of similar size; 0: never); after it, K-Means for large plants: prior radius at least
    `kmeans_min_radius_cm`, type's Table II r_max at least `kmeans_min_type_r_max_cm`, and
    at most `kmeans_max_occlusion` of the prior disk covered by other types' pixels; BFS for
    all others (dense, small, occluded plants).
    """

    kmeans_until_day: int = 0
    kmeans_min_radius_cm: float = 10.0
    kmeans_min_type_r_max_cm: float = 25.0
    kmeans_max_occlusion: float = 0.25

    def use_kmeans(self, type_r_max_cm: float, day: int, occlusion: float,
                   prior_radius_cm: float = math.inf) -> bool:
        """Whether K-Means tracks a plant of this type, at this prior radius, today."""
        if day <= self.kmeans_until_day:
            return True
        return (prior_radius_cm >= self.kmeans_min_radius_cm
                and type_r_max_cm >= self.kmeans_min_type_r_max_cm
                and occlusion <= self.kmeans_max_occlusion)


class MixedTracker(DiskTracker):
    """Per plant and day, K-Means or BFS by the MixedRule."""

    name = "mixed"

    def __init__(self, placement: Placement, params: ParameterSet | None = None,
                 limits: TrackingLimits | None = None, rule: MixedRule | None = None,
                 bfs: BFSConfig | None = None, kmeans: KMeansConfig | None = None) -> None:
        self.rule = rule if rule is not None else MixedRule()
        self.bfs_config = bfs if bfs is not None else BFSConfig()
        self.kmeans_config = kmeans if kmeans is not None else KMeansConfig()
        super().__init__(placement, params, limits)
        catalog = plant_catalog()
        self._type_r_max = {p.id: catalog.get(p.type).r_max_cm for p in placement.plants}

    def measure(self, frame: LabelFrame, prior, bounds: SearchBounds) -> dict[str, Measurement]:
        return {pid: m for pid, (m, _) in self._choose(frame, prior, bounds).items()}

    def _choose(self, frame: LabelFrame, prior, bounds: SearchBounds
                ) -> dict[str, tuple[Measurement, str]]:
        by_bfs = bfs_measure(frame, prior, bounds, self.label_ids, self.bfs_config)
        by_km = kmeans_measure(frame, prior, bounds, self.label_ids, self.kmeans_config)
        chosen = {}
        for p in prior.plants:
            disk: Disk = prior.disks[p.id]
            occ = other_cover(frame, disk, self.label_ids[p.id])
            if self.rule.use_kmeans(self._type_r_max[p.id], frame.day, occ, disk.radius_cm):
                chosen[p.id] = (by_km[p.id], "kmeans")
            else:
                chosen[p.id] = (by_bfs[p.id], "bfs")
        return chosen

    def update(self, frame: LabelFrame) -> TrackedState:
        prior = self.state.garden
        bounds = self.bounds(prior, self._gap(frame))
        return self.commit(frame, bounds, self._choose(frame, prior, bounds))
