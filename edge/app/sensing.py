"""Sensing: the overhead capture (archived, journaled, warped into the bed half's frame) and
the day's state estimate from it (segmentation, tracking), journaled and reported."""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from drivers.camera import CameraError, CameraSource, Capture
from edge.app.context import GardenContext
from edge.app.estimator import EstimationError, StateEstimator
from edge.app.machine import AppState
from edge.app.overlay import draw_garden
from edge.app.planner import Sensing
from edge.garden.state import GardenState
from edge.perception.rectify import rectify

log = logging.getLogger(__name__)
CAPTURE_REUSE_S = 300.0  # an estimate uses a capture of the same day at most this old


class SensingJob:
    """Captures and estimates of one garden. `sensing` is the day's overhead image with its
    label map (for prune points and servoing); `camera` may be swapped (tests)."""

    def __init__(self, garden: GardenContext, camera: CameraSource,
                 estimator: StateEstimator) -> None:
        self.garden = garden
        self.camera = camera
        self.estimator = estimator
        self.sensing: Sensing | None = None
        self._last_capture: tuple[int, dt.datetime, Capture] | None = None

    async def capture_action(self, day: int) -> dict[str, Any]:
        """A commanded or scheduled capture as the action: its result document."""
        self.garden.machine.to(AppState.SENSING, "capture")
        capture = await self.capture(day)
        return {"ok": capture is not None, "day": day,
                **({} if capture else {"reason": self.garden.report.status.last_error})}

    async def capture(self, day: int) -> Capture | None:
        """One overhead capture, archived and journaled; None (reason recorded and published)
        when the camera gives no fresh, valid image."""
        garden = self.garden
        journal = garden.journal_thread
        garden.report.set_action("capturing")
        try:
            capture = await self.camera.capture()
        except CameraError as exc:
            self._last_capture = None
            await journal.run(journal.journal.record_image, garden.cycle, day, None,
                              "refused", str(exc))
            garden.report.error("camera", str(exc), day)
            return None
        path = await garden.worker.run("archive", self._archive, capture, day)
        await journal.run(journal.journal.record_image, garden.cycle, day, str(path), "ok",
                          None, capture.taken_at.isoformat())
        if garden.config.camera.calibration is not None:
            capture = await garden.worker.run("rectify", self._rectified, capture)
        self._last_capture = (day, garden.clock.now(), capture)
        garden.report.event("captured", day=day, path=str(path))
        return capture

    def _rectified(self, capture: Capture) -> Capture:
        """The capture warped into the bed half's frame at camera.px_per_cm (the archive
        keeps the camera's own image)."""
        config = self.garden.config
        calibration = config.camera.calibration
        assert calibration is not None
        half = config.tools.halves[config.garden.half]
        bed = self.garden.placement.bed
        image = rectify(capture.image_bgr, calibration.fitted(),
                        (half.origin_x_mm, half.origin_y_mm), (bed.width_cm, bed.height_cm),
                        config.camera.px_per_cm)
        return dataclasses.replace(capture, image_bgr=image, encoded=None, truth_labels=None)

    def _archive(self, capture: Capture, day: int) -> Path:
        garden = self.garden
        folder = garden.config.data_path(garden.config.camera.archive_dir) / \
            f"c{garden.cycle}" / f"d{day:03d}"
        folder.mkdir(parents=True, exist_ok=True)
        local = garden.clock.now().astimezone(garden.schedule.tz)
        path = folder / f"{local:%H%M%S}{capture.suffix}"
        if capture.encoded is not None:
            tmp = path.with_suffix(path.suffix + ".part")
            tmp.write_bytes(capture.encoded)
            tmp.replace(path)
        return path

    async def estimate(self, day: int) -> GardenState | None:
        """The day's state from a fresh capture (the hour's, if just taken); None with the
        reason recorded and published when the image or the estimation fails."""
        garden = self.garden
        report = garden.report
        journal = garden.journal_thread
        garden.machine.to(AppState.SENSING, f"state estimation of day {day}")
        capture = None
        if self._last_capture is not None:
            cday, at, cap = self._last_capture
            if cday == day and (garden.clock.now() - at).total_seconds() <= CAPTURE_REUSE_S:
                capture = cap
        if capture is None:
            capture = await self.capture(day)
        if capture is None:
            report.event("estimation failed", day=day, reason=report.status.last_error)
            return None
        report.set_action("estimating")
        try:
            estimate = await garden.worker.run("state estimation", self.estimator.estimate,
                                               capture, day)
        except (EstimationError, ValueError) as exc:
            report.error("estimation", str(exc), day)
            report.event("estimation failed", day=day, reason=str(exc))
            return None
        await journal.run(journal.journal.save_state, garden.cycle, day,
                          estimate.state.to_dict(), garden.config.perception.segmentation)
        await journal.run(journal.journal.save_track, garden.cycle, day, estimate.tracker_output)
        metrics = {"coverage": round(float(estimate.metrics.coverage), 4),
                   "diversity": round(float(estimate.metrics.diversity), 4)}
        normalised = {t: round(float(v), 4) for t, v in estimate.metrics.normalised.items()}
        await journal.run(journal.journal.save_metrics, garden.cycle, day,
                          metrics["coverage"], metrics["diversity"], normalised,
                          garden.config.perception.segmentation)
        report.status.last_metrics = {"day": day, **metrics, "normalised": normalised}
        if estimate.labels is not None:
            bed = garden.placement.bed
            h, w = capture.image_bgr.shape[:2]
            self.sensing = Sensing(day, capture.image_bgr, estimate.labels,
                                   (w / bed.width_cm, h / bed.height_cm))
        report.event("state estimated", day=day, **metrics, normalised=normalised)
        if report.publish_image is not None:
            jpeg = await garden.worker.run("overlay", overlay_jpeg, capture.image_bgr,
                                           estimate.state)
            if jpeg is not None:
                report.publish_image(jpeg)
        return estimate.state

    async def state_of(self, day: int) -> GardenState | None:
        """The journaled state of `day`, None when the last one is of another day."""
        journal = self.garden.journal_thread
        found = await journal.run(journal.journal.latest_state, self.garden.cycle)
        if found is None or found[0] != day:
            return None
        return GardenState.from_dict(found[1])

    def restore_tracker(self) -> str | None:
        """Continue tracking from the last journaled state; the error, if it cannot."""
        found = self.garden.journal_thread.journal.latest_state(self.garden.cycle)
        if found is None:
            return None
        try:
            self.estimator.restore(GardenState.from_dict(found[1]))
        except Exception as exc:
            return f"cannot restore the state of day {found[0]}: {exc}"
        log.info("tracking continues from the journaled state of day %d", found[0])
        return None


OVERLAY_MAX_BYTES = 60_000
"""The overhead image entity's JPEG at most: under the shipped broker's 64 KiB packets."""
_OVERLAY_STEPS = ((960, 80), (720, 70), (540, 60), (400, 50), (280, 40))


def overlay_jpeg(image_bgr: np.ndarray, state: GardenState) -> bytes | None:
    """The capture with the tracked disks as a JPEG of at most OVERLAY_MAX_BYTES: the
    widest and best of a few sizes (960 px at quality 80 down to 280 px at 40) that fits;
    None when even the smallest does not."""
    drawn = draw_garden(image_bgr, state)
    h, w = drawn.shape[:2]
    for width, quality in _OVERLAY_STEPS:
        image = drawn
        if w > width:
            image = cv2.resize(drawn, (width, max(1, round(h * width / w))),
                               interpolation=cv2.INTER_AREA)
        ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if ok and data.size <= OVERLAY_MAX_BYTES:
            return data.tobytes()
    return None
