"""Running a tracker over a cycle of label maps, from arrays or from a folder of PNGs."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

from edge.errors import UserError
from edge.garden.state import Bed, Placement
from edge.garden.types import ParameterSet
from edge.tracking.base import DiskTracker, TrackingLimits
from edge.tracking.bfs import BFSTracker
from edge.tracking.kmeans import KMeansTracker
from edge.tracking.labels import LabelFrame, day_files, read_label_png
from edge.tracking.mixed import MixedTracker
from edge.tracking.state import TrackedState

TRACKERS = ("bfs", "kmeans", "mixed")


def make_tracker(name: str, placement: Placement, params: ParameterSet | None = None,
                 limits: TrackingLimits | None = None) -> DiskTracker:
    """A tracker by name (bfs, kmeans, mixed) with default options."""
    kinds: dict[str, type[DiskTracker]] = {
        "bfs": BFSTracker, "kmeans": KMeansTracker, "mixed": MixedTracker,
    }
    if name not in kinds:
        raise UserError(f"unknown tracker {name!r} (known: {', '.join(TRACKERS)})")
    return kinds[name](placement, params, limits)


def read_label_frames(folder: str | Path, bed: Bed) -> Iterator[LabelFrame]:
    """Each day_NNN.png of a folder as a LabelFrame spanning the bed, in day order, read
    lazily; UserError naming the file for an unreadable image or a size change."""
    shape: tuple[int, int] | None = None
    for day, path in day_files(folder):
        if day < 1:
            raise UserError(f"{path}: day {day} is not a garden day (days start at 1)")
        labels = read_label_png(path)
        if shape is not None and labels.shape != shape:
            raise UserError(f"label image {path} is {labels.shape[1]} x {labels.shape[0]} px,"
                            f" the earlier ones {shape[1]} x {shape[0]} px")
        shape = labels.shape
        yield LabelFrame.for_bed(labels, bed, day)


def track_cycle(tracker: DiskTracker, frames: Iterable[LabelFrame]) -> list[TrackedState]:
    """Update the tracker with each frame in order; the tracked state of every frame."""
    return [tracker.update(frame) for frame in frames]
