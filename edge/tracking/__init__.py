"""Bounding-disk tracking (seed paper, section V): label maps -> each plant's disk per day.

    tracker = make_tracker("kmeans", placement)           # or "bfs", "mixed"
    for frame in frames:                                  # LabelFrame per day, in order
        tracked = tracker.update(frame)                   # TrackedState: GardenState + per
                                                          # plant tracker name and confidence
    acu_ppi(frame, tracked.garden)                        # the paper's ACU and PPI per type
"""

from edge.tracking.base import (
    HIDDEN,
    PRIOR,
    WILTING,
    DiskTracker,
    Measurement,
    SearchBounds,
    TrackingLimits,
    wilted_radius_cm,
)
from edge.tracking.bfs import BFSConfig, BFSTracker
from edge.tracking.cycle import TRACKERS, make_tracker, read_label_frames, track_cycle
from edge.tracking.geometry import circle_iou
from edge.tracking.kmeans import KMeansConfig, KMeansTracker
from edge.tracking.labels import (
    LabelFrame,
    day_files,
    ids_to_rgb,
    read_label_png,
    rgb_to_ids,
    write_label_png,
)
from edge.tracking.metrics import DiskScores, acu_ppi, disk_ious, score_day
from edge.tracking.mixed import MixedRule, MixedTracker
from edge.tracking.state import TrackedState

__all__ = [
    "HIDDEN",
    "PRIOR",
    "TRACKERS",
    "WILTING",
    "BFSConfig",
    "BFSTracker",
    "DiskScores",
    "DiskTracker",
    "KMeansConfig",
    "KMeansTracker",
    "LabelFrame",
    "Measurement",
    "MixedRule",
    "MixedTracker",
    "SearchBounds",
    "TrackedState",
    "TrackingLimits",
    "acu_ppi",
    "circle_iou",
    "day_files",
    "disk_ious",
    "ids_to_rgb",
    "make_tracker",
    "read_label_frames",
    "read_label_png",
    "rgb_to_ids",
    "score_day",
    "track_cycle",
    "wilted_radius_cm",
    "write_label_png",
]
