"""The twin's on-board camera rendered from its own pose, not from the overhead frame.

A capture draws the garden's leaves again, in perspective from where the camera truly is
(`CaptureConditions.pose_error_cm`, `rotation_error_deg`, `height_error_cm` away from where
it is believed to be), each leaf as a flat layer at its own height: a plant's canopy height
at its centre, lower towards its rim (`LEAF_DROOP`), the higher leaves hiding the lower.
The light is the capture's own (another time of day than the overhead image: gain, tint,
sun and shadows cast in this view), then exposure, lens blur and sensor noise. The leaves'
shading texture and the soil are the garden's own (the same leaves and ground the overhead
camera sees): each pixel shows the texture where its ray meets its leaf, or the soil.

`drivers.sim.camera.render_onboard` (a warp of the overhead frame) stays for the tests of
the geometry; this is the view the twin's servoing and its benchmark see.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from drivers.sim.appearance import GardenAppearance
from drivers.sim.camera import MIN_DEPTH_CM, OnboardCamera, OnboardFrame, view_matrix
from drivers.sim.render import _ONE, _SHIFT, _draw_leaf, shade_field
from drivers.sim.styles import leaf_style
from drivers.sim.textures import DayLighting, textures
from edge.garden.state import GardenState
from edge.garden.types import plant_catalog

LEAF_DROOP = 0.35
"""A leaf at a plant's rim lies this fraction of the plant's height lower than its centre."""
_BORDER_BGR = (58, 72, 88)  # the bed's wooden frame, outside the bed


@dataclass(frozen=True)
class CaptureConditions:
    """What makes one on-board capture differ from the overhead image of the same day.

    lighting: the light at the capture. exposure: multiplies the image (auto-exposure's
    error; 1 = as lit). blur_px: sd of the lens / motion blur, px. read_noise: sd of the
    sensor noise, 0..255 levels; shot_noise: its sd per sqrt(level). pose_error_cm,
    rotation_error_deg, height_error_cm: where the camera truly is minus where it is
    believed to be (x, y cm; degrees about the vertical; cm). seed: the sensor noise of
    this capture.
    """

    lighting: DayLighting
    exposure: float = 1.0
    blur_px: float = 0.0
    read_noise: float = 0.0
    shot_noise: float = 0.0
    pose_error_cm: tuple[float, float] = (0.0, 0.0)
    rotation_error_deg: float = 0.0
    height_error_cm: float = 0.0
    seed: int = 0

    @classmethod
    def draw(cls, seed: int, day: int, capture: int = 0) -> CaptureConditions:
        """A capture's conditions drawn from (seed, day, capture): the day's on-board light
        (not the overhead image's: another time of day) and, per capture, exposure, blur,
        noise and a small pose error (sd 0.15 cm, 0.5 degrees, 0.5 cm)."""
        rng = np.random.default_rng([seed, max(0, day), capture, 0x0B0A])
        return cls(
            lighting=DayLighting.for_day(seed, day, stream=1),
            exposure=float(np.clip(rng.normal(1.0, 0.08), 0.8, 1.2)),
            blur_px=float(rng.uniform(0.3, 1.2)),
            read_noise=float(rng.uniform(1.0, 4.0)),
            shot_noise=float(rng.uniform(0.1, 0.35)),
            pose_error_cm=(float(rng.normal(0, 0.15)), float(rng.normal(0, 0.15))),
            rotation_error_deg=float(rng.normal(0, 0.5)),
            height_error_cm=float(rng.normal(0, 0.5)),
            seed=int(rng.integers(2**31)),
        )

    @classmethod
    def ideal(cls, day: int = 0) -> CaptureConditions:
        """Neutral light, no blur, noise or pose error (for geometry tests)."""
        return cls(DayLighting.neutral(day))


def leaf_height_cm(canopy_height_cm: float, distance_cm: float, radius_cm: float) -> float:
    """Height of a leaf whose blade centre lies `distance_cm` from its plant's centre."""
    if radius_cm <= 0:
        return canopy_height_cm
    t = min(1.0, distance_cm / radius_cm)
    return max(0.0, canopy_height_cm * (1.0 - LEAF_DROOP * t * t))


def render_onboard_view(
    state: GardenState,
    appearance: GardenAppearance,
    camera: OnboardCamera,
    x_cm: float,
    y_cm: float,
    *,
    conditions: CaptureConditions,
    soil_px_per_cm: float,
    soil_seed: int | None = None,
) -> OnboardFrame:
    """What the on-board camera believed to be at (x_cm, y_cm, camera.height_cm) sees of
    the garden `state` drawn with `appearance`, under `conditions`.

    soil_px_per_cm / soil_seed: the overhead render's scale and texture seed (default: the
    appearance's), whose soil texture is the ground. The frame's `camera` and `center_cm`
    are the true ones (with the pose error).
    """
    true_cam = dataclasses.replace(
        camera, height_cm=max(MIN_DEPTH_CM + 1.0, camera.height_cm + conditions.height_error_cm),
        rotation_deg=camera.rotation_deg + conditions.rotation_error_deg)
    cx = float(x_cm) + conditions.pose_error_cm[0]
    cy = float(y_cm) + conditions.pose_error_cm[1]
    w, h = true_cam.resolution
    th = math.radians(true_cam.rotation_deg)
    cos, sin = math.cos(th), math.sin(th)
    u0, v0 = w / 2 - 0.5, h / 2 - 0.5

    def project(z_cm: float):
        k = true_cam.cm_per_px_at(z_cm)

        def to_px(pts_cm: np.ndarray) -> np.ndarray:
            dx, dy = pts_cm[:, 0] - cx, pts_cm[:, 1] - cy
            q = np.empty(pts_cm.shape, np.float64)
            q[:, 0] = (cos * dx + sin * dy) / k + u0
            q[:, 1] = (-sin * dx + cos * dy) / k + v0
            return np.round(q * _ONE).astype(np.int32)

        return to_px, 1.0 / k

    catalog = plant_catalog()
    labels = np.zeros((h, w), np.uint8)
    instances = np.zeros((h, w), np.int32)
    alpha = np.zeros((h, w), np.uint8)
    zmap = np.zeros((h, w), np.float32)
    canvas = np.zeros((h, w, 3), np.uint8)

    # every leaf of the plants that can reach into the view, lowest first
    half_diag_cm = 0.5 * math.hypot(w, h)
    layers = []
    for i, p in enumerate(state.plants):
        disk = state.disks[p.id]
        top = min(state.height_cm(p.id), true_cam.height_cm - MIN_DEPTH_CM)
        reach = half_diag_cm * true_cam.cm_per_px_at(top) + disk.radius_cm + 1.0
        if math.dist(disk.center_cm, (cx, cy)) > reach:
            continue
        for j, leaf in enumerate(appearance.drawn_leaves(state, p.id)):
            z = leaf_height_cm(top, math.dist(leaf.center_cm, disk.center_cm), disk.radius_cm)
            layers.append((z, i, j, p, leaf))
    layers.sort(key=lambda t: t[:3])
    for z, i, _, p, leaf in layers:
        to_px, px_per_cm = project(z)
        _draw_leaf(leaf, catalog.label_id(p.type), i + 1, to_px, px_per_cm, canvas, alpha,
                   labels, instances)
        for blade in leaf.blades:
            cv2.fillPoly(zmap, [to_px(blade)], float(z), cv2.LINE_8, _SHIFT)

    rng = np.random.default_rng([conditions.seed, 0x0B0B])
    seed = soil_seed if soil_seed is not None else appearance.seed
    bed = state.placement.bed
    ground = textures(seed, round(bed.height_cm * soil_px_per_cm),
                      round(bed.width_cm * soil_px_per_cm), soil_px_per_cm, soil_px_per_cm)
    # the leaves' own shading: the bed's leaf texture where each pixel's ray meets its leaf
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
    du, dv = uu - np.float32(u0), vv - np.float32(v0)
    k = np.maximum(true_cam.height_cm - zmap, MIN_DEPTH_CM) / np.float32(true_cam.focal_px)
    map_x = (cx + k * (cos * du - sin * dv)) * soil_px_per_cm - 0.5
    map_y = (cy + k * (sin * du + cos * dv)) * soil_px_per_cm - 0.5
    leaf_noise = cv2.remap(ground.leaf_noise, map_x.astype(np.float32),
                           map_y.astype(np.float32), cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REFLECT)
    amp = np.zeros(len(catalog.types) + 1, np.float32)
    for t in catalog.types:
        amp[catalog.label_id(t.name)] = leaf_style(t.name).texture
    shading = amp[labels] * leaf_noise + 1.0

    soil = _soil_view(ground.soil_bgr, soil_px_per_cm, true_cam, cx, cy)
    light = conditions.lighting
    soil_px_per_cm0 = 1.0 / true_cam.cm_per_px_at(0.0)
    sub = max(1, int(soil_px_per_cm0 / 2.0))
    mult = shade_field(zmap[sub // 2 :: sub, sub // 2 :: sub], light, soil_px_per_cm0,
                       soil_px_per_cm0, rotation_deg=true_cam.rotation_deg, subsample=sub)
    if mult.shape != (h, w):
        mult = cv2.resize(mult, (w, h), interpolation=cv2.INTER_LINEAR)

    cv2.bitwise_and(canvas, canvas, dst=canvas, mask=(alpha > 0).view(np.uint8))
    bare = 1.0 - alpha.astype(np.float32) / 255.0
    img = canvas.astype(np.float32) * shading[:, :, None]
    img += soil * (bare * np.float32(light.soil_gain))[:, :, None]
    img *= mult[:, :, None]
    img *= np.float32(light.gain * conditions.exposure) * np.asarray(light.tint_bgr, np.float32)
    if conditions.blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), conditions.blur_px)
    if conditions.read_noise > 0 or conditions.shot_noise > 0:
        sd = np.sqrt(conditions.read_noise ** 2
                     + conditions.shot_noise ** 2 * np.clip(img, 0, 255))
        img += sd * rng.standard_normal(img.shape, dtype=np.float32)
    image = np.clip(img, 0, 255).astype(np.uint8)
    return OnboardFrame(image_bgr=image, labels=labels, instances=instances, camera=true_cam,
                        center_cm=(cx, cy), cm_per_px=true_cam.cm_per_px_at(0.0))


def _soil_view(soil: np.ndarray, px_per_cm: float, camera: OnboardCamera, cx: float,
               cy: float) -> np.ndarray:
    """The bed's soil texture `soil` (float32 BGR, px_per_cm) as the camera at (cx, cy)
    sees the soil plane."""
    w, h = camera.resolution
    m = view_matrix(px_per_cm, px_per_cm, camera, cx, cy, 0.0)
    return cv2.warpAffine(soil, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=_BORDER_BGR)
