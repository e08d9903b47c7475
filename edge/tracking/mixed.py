"""The mixed tracker (seed paper, section V): K-Means for large plants and early, less
occluded days, BFS for dense, small plants; both measured from one shared prior each day.

The rule (MixedRule) is configurable; its default gives K-Means the large plants (prior
radius at least 10 cm) whose prior disk is at most 10 % covered by other types' pixels.
It was tuned on one rendered garden of an earlier calibrated set with smaller plants. On
gardens grown with today's set it loses to K-Means alone, which is the app's default
tracker now. On four gardens that are not the held-out ones (random protocol placements
from default_rng(31337), seeds 4242-4245, true labels at 3 px/cm, days 20-60, the limits
of edge.tracking.base, hidden plants grown by half the ample-water growth):
    tracker    ACU    PPI    circle IoU (worst garden)
    BFS        0.303  0.899  0.687 (0.642)
    K-Means    0.361  0.976  0.844 (0.764)
    mixed      0.303  0.900  0.692 (0.639)
    true disks 0.363  0.988  1
(before hidden plants grew: BFS 0.582, K-Means 0.698, mixed 0.585.)
The paper's figures of merit choose K-Means as well: it has both the highest ACU (the share
of a disk its plant fills) and the highest PPI (the share of a plant's pixels inside its
disk). BFS floods from the centre through the plant's own pixels, so a neighbour's leaf
across the plant cuts off its far side; K-Means takes every pixel of the type nearer to
its plant than to the type's other plant. The held-out gardens' figures are in the README's
benchmark table (tools/eval_tracking.py --held-out 10).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from edge.garden.state import Disk, GardenState, Placement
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
    kmeans_min_type_r_max_cm: float = 0.0
    kmeans_max_occlusion: float = 0.1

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

    def measure(self, frame: LabelFrame, prior: GardenState,
                bounds: SearchBounds) -> dict[str, Measurement]:
        return {pid: m for pid, (m, _) in self._choose(frame, prior, bounds).items()}

    def _choose(self, frame: LabelFrame, prior: GardenState, bounds: SearchBounds
                ) -> dict[str, tuple[Measurement, str]]:
        """Both measurements from the shared prior; per plant the one the rule picks."""
        use_km: set[str] = set()
        for p in prior.plants:
            disk: Disk = prior.disks[p.id]
            occ = other_cover(frame, disk, self.label_ids[p.id])
            if self.rule.use_kmeans(self._type_r_max[p.id], frame.day, occ, disk.radius_cm):
                use_km.add(p.id)
        # K-Means clusters a type's pixels among all plants of the type, so it runs for every
        # type with a plant it tracks; BFS runs only for the plants it tracks.
        km_types = {self.label_ids[pid] for pid in use_km}
        km_ids = {pid: t for pid, t in self.label_ids.items() if t in km_types}
        bfs_ids = {pid: t for pid, t in self.label_ids.items() if pid not in use_km}
        by_km = kmeans_measure(frame, prior, bounds, km_ids, self.kmeans_config)
        by_bfs = bfs_measure(frame, prior, bounds, bfs_ids, self.bfs_config)
        return {pid: (by_km[pid], "kmeans") if pid in use_km else (by_bfs[pid], "bfs")
                for pid in self.label_ids}

    def update(self, frame: LabelFrame) -> TrackedState:
        prior = self.state.garden
        bounds = self.bounds(prior, self._gap(frame))
        return self.commit(frame, bounds, self._choose(frame, prior, bounds))
