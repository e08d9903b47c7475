"""State estimation: an overhead capture -> label map -> tracked GardenState of the day.

The label map comes from the ONNX segmentation model (`edge.perception`, with the location
prior from yesterday's state), or, on the twin, from the twin camera's exact labels
(`twin-truth`). The bounding-disk tracker (`edge.tracking`) turns it into the day's disks.
`estimate()` is heavy (ONNX, OpenCV): call it in the worker, never on the event loop.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from drivers.camera import Capture
from edge.garden.metrics import GardenMetrics, metrics_from_labels
from edge.garden.state import GardenState, Placement
from edge.garden.types import ParameterSet

log = logging.getLogger(__name__)


class EstimationError(Exception):
    """The day's state cannot be estimated from this capture; the message says why."""


@dataclass(frozen=True)
class Estimate:
    """The day's tracked state, the tracker's per-plant output, the image's metrics, and the
    label map it came from (0 soil, catalog label ids; it spans the bed)."""

    state: GardenState
    tracker_output: dict[str, Any]
    metrics: GardenMetrics
    labels: np.ndarray | None = None


class StateEstimator(Protocol):
    """Capture -> Estimate (synchronous and heavy: run it in the worker)."""

    def estimate(self, capture: Capture, day: int) -> Estimate:
        """The garden on `day` from `capture`; EstimationError when it cannot be made."""
        ...

    def restore(self, state: GardenState) -> None:
        """Continue tracking from `state` (after a restart)."""
        ...


class TrackingEstimator:
    """Segmentation (`onnx` model or `twin-truth`) then a bounding-disk tracker by name."""

    def __init__(self, placement: Placement, params: ParameterSet, *, segmentation: str,
                 tracker: str, model_path: Path | None = None, px_per_cm: float = 4.0,
                 flip_tta: bool = False) -> None:
        from edge.tracking import make_tracker

        self.placement = placement
        self.params = params
        self.segmentation = segmentation
        self.px_per_cm = px_per_cm
        self.tracker = make_tracker(tracker, placement, params)
        self.model: Any = None
        if segmentation == "onnx":
            from edge.perception.segmentation import SegmentationModel

            if model_path is None or not model_path.is_file():
                raise EstimationError(f"segmentation model {model_path} not found")
            self.model = SegmentationModel.load(model_path, flip_tta=flip_tta)

    def labels(self, capture: Capture) -> np.ndarray:
        """The capture's label map (0 soil, catalog label ids)."""
        if self.segmentation == "twin-truth":
            if capture.truth_labels is None:
                raise EstimationError(f"{capture.origin}: no twin labels (twin-truth needs the "
                                      "twin camera)")
            return capture.truth_labels
        from edge.perception.prior import LocationPrior

        prior = LocationPrior.from_state(self.tracker.state.garden, self.params)
        try:
            return self.model.segment(capture.image_bgr, self.px_per_cm, prior).labels
        except ValueError as exc:
            raise EstimationError(f"segmentation failed: {exc}") from None

    def estimate(self, capture: Capture, day: int) -> Estimate:
        """Segment, track, and measure the day's metrics."""
        from edge.tracking import LabelFrame

        labels = self.labels(capture)
        if labels.ndim != 2 or labels.size == 0:
            raise EstimationError(f"label map of shape {labels.shape} is not an image")
        previous = self.tracker.state.day
        if day <= previous:
            raise EstimationError(f"day {day} is not after the last tracked day {previous}")
        frame = LabelFrame.for_bed(labels, self.placement.bed, day)
        tracked = self.tracker.update(frame)
        metrics = metrics_from_labels(labels, self.placement.type_names)
        return Estimate(tracked.garden, tracked.to_dict(), metrics, labels)

    def restore(self, state: GardenState) -> None:
        """Continue from a journaled state: the tracker's prior becomes `state`."""
        self.tracker.resume(state)
