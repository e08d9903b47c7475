"""Warp an overhead camera image into a bed half's frame: pixel (u, v) of the result is bed
point (u, v) / px_per_cm cm, so segmentation, tracking and servoing all work in bed cm.

The camera's calibration (`servo.OverheadCalibration`) maps gantry mm to image pixels; the
bed half's origin is its gantry mm at bed (0, 0) (gantry mm = origin + 10 * bed cm).
"""

from __future__ import annotations

import cv2
import numpy as np

from edge.perception.servo import OverheadCalibration


def bed_to_image(calibration: OverheadCalibration, origin_mm: tuple[float, float],
                 px_per_cm: float) -> np.ndarray:
    """The 2 x 3 affine map from rectified bed pixels to camera image pixels."""
    if not px_per_cm > 0:
        raise ValueError(f"px_per_cm must be > 0, got {px_per_cm}")
    a = np.asarray(calibration.matrix, np.float64)  # gantry mm -> image px
    scale = 10.0 / px_per_cm  # mm per rectified pixel
    linear = a[:, :2] * scale
    offset = a[:, :2] @ np.asarray(origin_mm, np.float64) + a[:, 2]
    return np.hstack([linear, offset[:, None]])


def rectify(image_bgr: np.ndarray, calibration: OverheadCalibration,
            origin_mm: tuple[float, float], size_cm: tuple[float, float],
            px_per_cm: float) -> np.ndarray:
    """The bed half of `size_cm` (width, height) as seen in `image_bgr`, at `px_per_cm`;
    parts outside the camera's view are black."""
    if image_bgr is None or image_bgr.ndim != 3 or image_bgr.dtype != np.uint8:
        raise ValueError("rectify needs an 8-bit colour image")
    size = (max(1, round(size_cm[0] * px_per_cm)), max(1, round(size_cm[1] * px_per_cm)))
    m = bed_to_image(calibration, origin_mm, px_per_cm)
    return cv2.warpAffine(image_bgr, m, size, flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))
