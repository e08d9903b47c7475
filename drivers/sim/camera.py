"""The twin's on-board camera: what a downward camera on the gantry sees of an overhead frame.

A pinhole camera at (x, y) cm over the bed, `height_cm` above the soil, looking straight down,
its image's +u axis turned `rotation_deg` from the bed's +x axis towards +y. A point at height
z (cm) appears magnified by height_cm / (height_cm - z) about the image centre relative to the
soil, so the image scale depends on the height above the canopy, as the servoing's multi-scale
search expects.

The view is made from the overhead frame itself (so it is the same scene, geometrically
consistent with it): the lit soil is warped as the plane z = 0, then every plant seen is
warped as a flat layer at its canopy height and pasted in order of height (tallest last).
With `parallax=False` the whole overhead image is warped as the plane z = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from drivers.sim.render import OverheadFrame
from edge.garden.types import plant_catalog

_BORDER_BGR = (58, 72, 88)  # the bed's wooden frame, outside the bed
MIN_DEPTH_CM = 1.0
"""Plants closer than this to the camera are drawn as if this far below it."""


@dataclass(frozen=True)
class OnboardCamera:
    """A downward pinhole camera on the gantry.

    fov_deg: horizontal field of view (across the image width), degrees. resolution: (width,
    height) px, square pixels. height_cm: the camera above the soil. rotation_deg: the image's
    +u axis from the bed's +x axis towards +y, degrees.
    """

    fov_deg: float = 62.2
    resolution: tuple[int, int] = (640, 480)
    height_cm: float = 70.0
    rotation_deg: float = 0.0

    def __post_init__(self) -> None:
        if not 1.0 <= self.fov_deg <= 170.0:
            raise ValueError(f"fov_deg must lie in 1..170, got {self.fov_deg}")
        w, h = self.resolution
        if int(w) != w or int(h) != h or w < 8 or h < 8:
            raise ValueError(f"resolution must be two integers >= 8 px, got {self.resolution}")
        if not (math.isfinite(self.height_cm) and self.height_cm > 0):
            raise ValueError(f"height_cm must be > 0, got {self.height_cm}")
        if not math.isfinite(self.rotation_deg):
            raise ValueError(f"rotation_deg must be finite, got {self.rotation_deg}")

    @property
    def focal_px(self) -> float:
        """Focal length in pixels."""
        return 0.5 * self.resolution[0] / math.tan(math.radians(self.fov_deg) / 2)

    def cm_per_px_at(self, z_cm: float = 0.0) -> float:
        """Image scale (cm per px) on the plane z_cm above the soil."""
        return max(self.height_cm - z_cm, MIN_DEPTH_CM) / self.focal_px

    def footprint_cm(self, z_cm: float = 0.0) -> tuple[float, float]:
        """(width, height) in cm of what the image covers on the plane z_cm."""
        k = self.cm_per_px_at(z_cm)
        return (self.resolution[0] * k, self.resolution[1] * k)


@dataclass(frozen=True, eq=False)
class OnboardFrame:
    """An on-board image and its ground truth.

    image_bgr: uint8 h x w x 3. labels / instances: as in OverheadFrame, as seen by this
    camera. center_cm: the bed point under the image centre (the camera's true x, y).
    cm_per_px: the scale on the soil plane; `cm_per_px_at(z)` on another plane.
    """

    image_bgr: np.ndarray
    labels: np.ndarray
    instances: np.ndarray
    camera: OnboardCamera
    center_cm: tuple[float, float]
    cm_per_px: float

    def cm_per_px_at(self, z_cm: float) -> float:
        """Image scale (cm per px) on the plane z_cm above the soil."""
        return self.camera.cm_per_px_at(z_cm)

    def overhead_scale(self, px_per_cm: float, z_cm: float = 0.0) -> float:
        """Factor that resizes this image to an overhead image of `px_per_cm`, for the plane
        z_cm (the servoing's template scale)."""
        return self.cm_per_px_at(z_cm) * px_per_cm

    def pixel_to_bed_cm(self, u_px: float, v_px: float, z_cm: float = 0.0) -> tuple[float, float]:
        """Image point (u, v; pixel centres at integers) to the bed point (cm) it shows on the
        plane z_cm."""
        w, h = self.camera.resolution
        k = self.cm_per_px_at(z_cm)
        th = math.radians(self.camera.rotation_deg)
        du, dv = (u_px + 0.5 - w / 2) * k, (v_px + 0.5 - h / 2) * k
        return (self.center_cm[0] + math.cos(th) * du - math.sin(th) * dv,
                self.center_cm[1] + math.sin(th) * du + math.cos(th) * dv)

    def bed_cm_to_pixel(self, x_cm: float, y_cm: float, z_cm: float = 0.0) -> tuple[float, float]:
        """Bed point (cm) at height z_cm to the image point (u, v) that shows it."""
        w, h = self.camera.resolution
        k = self.cm_per_px_at(z_cm)
        th = math.radians(self.camera.rotation_deg)
        dx, dy = x_cm - self.center_cm[0], y_cm - self.center_cm[1]
        du = (math.cos(th) * dx + math.sin(th) * dy) / k
        dv = (-math.sin(th) * dx + math.cos(th) * dy) / k
        return (du + w / 2 - 0.5, dv + h / 2 - 0.5)

    def aligned_image(self) -> np.ndarray:
        """The image turned back to the bed's axes (u along +x, v along +y), same size; corners
        that fall outside the image are black."""
        w, h = self.camera.resolution
        m = cv2.getRotationMatrix2D((w / 2 - 0.5, h / 2 - 0.5), -self.camera.rotation_deg, 1.0)
        return cv2.warpAffine(self.image_bgr, m, (w, h), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))


def _view_matrix(
    frame: OverheadFrame, camera: OnboardCamera, x_cm: float, y_cm: float, z_cm: float
) -> np.ndarray:
    """2 x 3 affine from on-board pixel (u, v) to overhead pixel (col, row) for plane z_cm."""
    return view_matrix(frame.px_per_cm_x, frame.px_per_cm_y, camera, x_cm, y_cm, z_cm)


def view_matrix(px_per_cm_x: float, px_per_cm_y: float, camera: OnboardCamera, x_cm: float,
                y_cm: float, z_cm: float) -> np.ndarray:
    """2 x 3 affine from on-board pixel (u, v) of the camera over (x_cm, y_cm) to the pixel
    (col, row) of a bed image of that scale (px/cm), for the plane z_cm."""
    w, h = camera.resolution
    k = camera.cm_per_px_at(z_cm)
    th = math.radians(camera.rotation_deg)
    c, s = math.cos(th), math.sin(th)
    sx, sy = px_per_cm_x, px_per_cm_y
    u0, v0 = 0.5 - w / 2, 0.5 - h / 2
    return np.array([
        [sx * k * c, -sx * k * s, sx * (x_cm + k * (c * u0 - s * v0)) - 0.5],
        [sy * k * s, sy * k * c, sy * (y_cm + k * (s * u0 + c * v0)) - 0.5],
    ])


def render_onboard(
    frame: OverheadFrame,
    camera: OnboardCamera,
    x_cm: float,
    y_cm: float,
    *,
    parallax: bool = True,
) -> OnboardFrame:
    """What the on-board camera at (x_cm, y_cm, camera.height_cm) sees of the frame's scene.

    parallax: plants as flat layers at their canopy heights (True) or the whole scene as the
    soil plane (False, a pure warp of the overhead image).
    """
    w, h = camera.resolution
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    nearest = cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP

    def warp(src: np.ndarray, m: np.ndarray, interp: int, border: object) -> np.ndarray:
        return cv2.warpAffine(src, m, (w, h), flags=interp, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=border)

    m0 = _view_matrix(frame, camera, x_cm, y_cm, 0.0)
    instances = warp(frame.instances, m0, nearest, 0)
    if not parallax:
        image = warp(frame.image_bgr, m0, flags, _BORDER_BGR)
    else:
        image = warp(frame.background_bgr, m0, flags, _BORDER_BGR)
        seen = np.unique(instances)
        layers = sorted(
            (frame.heights_cm[frame.plant_ids[i - 1]], i) for i in seen.tolist() if i > 0
        )
        instances = np.zeros((h, w), np.int32)
        for z_cm, i in layers:
            m = _view_matrix(frame, camera, x_cm, y_cm, z_cm)
            inst = warp(frame.instances, m, nearest, 0)
            mask = inst == i
            if not mask.any():
                continue
            layer = warp(frame.image_bgr, m, flags, _BORDER_BGR)
            image[mask] = layer[mask]
            instances[mask] = i
    cat = plant_catalog()
    lut = np.array([0] + [cat.label_id(t) for t in frame.type_names], np.uint8)
    return OnboardFrame(
        image_bgr=image,
        labels=lut[instances],
        instances=instances,
        camera=camera,
        center_cm=(float(x_cm), float(y_cm)),
        cm_per_px=camera.cm_per_px_at(0.0),
    )
