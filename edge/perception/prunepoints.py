"""Prune points (seed paper, section VI-A): candidate leaf centres of a plant, and the choice.

Candidates come from the baseline (halfway between the plant centre and extreme points of
its mask) or from the learned leaf-centre heatmap (an ONNX model run on a crop of the plant
out to 1.5 radii, masked by its disk), extracted by the paper's recursive procedure.
Selection drops points within 3 cm of the disk's edge, prefers points 10 cm or more inside
the bed (where the on-board camera can be localised), and picks the point closest to the
neighbour whose radius shrinks fastest over the last days, or, with no shrinking neighbour,
the point nearest the centre that is still on a leaf.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from edge.garden.state import Disk, GardenState
from edge.perception.model_card import (
    MODELS_DIR,
    ModelError,
    Normalisation,
    OnnxIO,
    check_io,
    load_card,
    open_session,
)

CROP_RADII = 1.5  # a crop spans the disk centre +- 1.5 radii
DEFAULT_PRUNEPOINT_MODEL = MODELS_DIR / "prunepoints.onnx"


@dataclass(frozen=True)
class PlantCrop:
    """A square crop of an image around a plant: pixels, labels, and its cm geometry."""

    image_bgr: np.ndarray
    mask: np.ndarray  # bool: the plant's type inside its disk (from the label map)
    origin_cm: tuple[float, float]  # bed point at the crop's top-left corner
    cm_per_px: float

    def px_to_cm(self, col: float, row: float) -> tuple[float, float]:
        return (self.origin_cm[0] + (col + 0.5) * self.cm_per_px,
                self.origin_cm[1] + (row + 0.5) * self.cm_per_px)

    def cm_to_px(self, x_cm: float, y_cm: float) -> tuple[float, float]:
        return ((x_cm - self.origin_cm[0]) / self.cm_per_px - 0.5,
                (y_cm - self.origin_cm[1]) / self.cm_per_px - 0.5)


def plant_crop(image_bgr: np.ndarray, labels: np.ndarray, px_per_cm: tuple[float, float],
               disk: Disk, label_id: int, crop_px: int, mask_by_disk: bool = True) -> PlantCrop:
    """Cut the plant out to +-1.5 r, resize to crop_px, blank what lies outside the disk.

    `labels` may be at another scale than the image (e.g. the segmentation's model scale);
    it is resampled to the crop.
    """
    half_cm = max(CROP_RADII * disk.radius_cm, 1.0)
    x0, y0 = disk.center_cm[0] - half_cm, disk.center_cm[1] - half_cm
    k = 2 * half_cm / crop_px  # cm per crop px

    def warp(src: np.ndarray, sx: float, sy: float, interp: int) -> np.ndarray:
        m = np.array([[k * sx, 0, x0 * sx + 0.5 * k * sx - 0.5],
                      [0, k * sy, y0 * sy + 0.5 * k * sy - 0.5]])
        return cv2.warpAffine(src, m, (crop_px, crop_px), flags=interp | cv2.WARP_INVERSE_MAP,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    img = warp(image_bgr, px_per_cm[0], px_per_cm[1], cv2.INTER_AREA if k * px_per_cm[0] > 1
               else cv2.INTER_LINEAR)
    ls = (labels.shape[1] / image_bgr.shape[1] * px_per_cm[0],
          labels.shape[0] / image_bgr.shape[0] * px_per_cm[1])
    lab = warp(labels, ls[0], ls[1], cv2.INTER_NEAREST)
    yy, xx = np.mgrid[0:crop_px, 0:crop_px]
    inside = np.hypot((xx + 0.5) * k + x0 - disk.center_cm[0],
                      (yy + 0.5) * k + y0 - disk.center_cm[1]) <= disk.radius_cm
    if mask_by_disk:
        img = np.where(inside[..., None], img, 0).astype(np.uint8)
    return PlantCrop(img, (lab == label_id) & inside, (x0, y0), k)


def baseline_candidates(crop: PlantCrop, center_cm: tuple[float, float],
                        sectors: int = 8) -> list[tuple[float, float]]:
    """Halfway between the centre and the farthest mask point in each angular sector (cm)."""
    rows, cols = np.nonzero(crop.mask)
    if rows.size == 0:
        return []
    xs = crop.origin_cm[0] + (cols + 0.5) * crop.cm_per_px
    ys = crop.origin_cm[1] + (rows + 0.5) * crop.cm_per_px
    dx, dy = xs - center_cm[0], ys - center_cm[1]
    dist = np.hypot(dx, dy)
    sector = ((np.arctan2(dy, dx) + math.pi) / (2 * math.pi) * sectors).astype(int) % sectors
    out = []
    for s in range(sectors):
        sel = np.flatnonzero(sector == s)
        if sel.size == 0:
            continue
        j = sel[np.argmax(dist[sel])]
        out.append((float(center_cm[0] + dx[j] / 2), float(center_cm[1] + dy[j] / 2)))
    return out


def on_mask(crop: PlantCrop, points_cm: Sequence[tuple[float, float]]
            ) -> list[tuple[float, float]]:
    """The points (bed cm) that fall on the plant's mask in `crop`."""
    out = []
    for x, y in points_cm:
        col, row = (round(v) for v in crop.cm_to_px(x, y))  # as extract_points rounds
        if 0 <= row < crop.mask.shape[0] and 0 <= col < crop.mask.shape[1] \
                and crop.mask[row, col]:
            out.append((x, y))
    return out


def extract_points(heatmap: np.ndarray, mask: np.ndarray, *, threshold: float = 0.3,
                   suppress_px: int = 4, peak_mass: float | None = None,
                   min_peak: float = 0.3, max_rounds: int = 6, peak_window_px: int = 5,
                   ) -> list[tuple[float, float]]:
    """The paper's recursive extraction: (col, row) points in heatmap pixels.

    Normalise to 0..1 and keep what lies above the threshold; every peak there (a local
    maximum over `peak_window_px`, refined to the centroid of its 3 x 3 neighbourhood) is a
    leaf centre, unless it lies within `suppress_px` of one already found (the same leaf);
    points off the mask are dropped. The round's clusters above the threshold are then
    spent, what is left is re-normalised and the next round finds less certain leaves,
    until the expected number of leaves (the heatmap's mass over one peak's mass) is reached
    or what is left peaks below `min_peak` of the first maximum.
    """
    h = np.clip(heatmap.astype(np.float32), 0, None)
    if peak_mass is None:
        peak_mass = 2 * math.pi * (1.5**2)
    expected = max(1, round(float(h.sum()) / peak_mass))
    first_max = float(h.max())
    points: list[tuple[float, float]] = []
    found: list[tuple[float, float]] = []  # every peak, on the mask or not
    work = h.copy()
    window = np.ones((peak_window_px, peak_window_px), np.uint8)
    for _ in range(max_rounds):
        top = float(work.max())
        if top <= min_peak * first_max or top <= 1e-6 or len(points) >= expected:
            break
        norm = work / top
        above = norm > threshold
        rows, cols = np.nonzero(above & (norm >= cv2.dilate(norm, window)))
        pad = np.pad(norm, 1)
        for i in np.argsort(-norm[rows, cols], kind="stable"):
            r, c = int(rows[i]), int(cols[i])
            w = pad[r:r + 3, c:c + 3]  # the 3 x 3 neighbourhood, centred on (r, c)
            total = float(w.sum())
            cx = c + float((w.sum(axis=0) * (np.arange(3) - 1)).sum()) / total
            cy = r + float((w.sum(axis=1) * (np.arange(3) - 1)).sum()) / total
            if any(math.dist((cx, cy), q) <= suppress_px for q in found):
                continue
            found.append((cx, cy))
            rr, cc = round(cy), round(cx)
            if 0 <= rr < mask.shape[0] and 0 <= cc < mask.shape[1] and mask[rr, cc]:
                points.append((cx, cy))
            if len(points) >= expected:
                break
        work[above] = 0.0  # clusters found this round are spent
    return points


@dataclass(frozen=True)
class PrunePoint:
    """The chosen point (bed cm) and why it was chosen."""

    point_cm: tuple[float, float]
    reason: str
    candidates: int


def radius_trend_cm_per_day(history: Sequence[GardenState], plant_id: str,
                            days: int = 5) -> float | None:
    """Least-squares slope of a plant's radius over the last `days` states (cm per day)."""
    recent = [s for s in history if plant_id in s.disks][-days:]
    if len(recent) < 2:
        return None
    t = np.array([s.day for s in recent], float)
    r = np.array([s.disks[plant_id].radius_cm for s in recent], float)
    if np.ptp(t) == 0:
        return None
    return float(np.polyfit(t, r, 1)[0])


def select_prune_point(plant_id: str, candidates: Sequence[tuple[float, float]],
                       history: Sequence[GardenState], on_leaf: Sequence[bool] | None = None,
                       *, edge_margin_cm: float = 3.0, bed_margin_cm: float = 10.0,
                       neighbour_radius_cm: float = 40.0, trend_days: int = 5,
                       min_shrink_cm_per_day: float = 0.05) -> PrunePoint | None:
    """Choose one candidate for `plant_id` from its disk in the latest state of `history`.

    Points within `edge_margin_cm` of the disk's edge are dropped. Points within
    `bed_margin_cm` of the bed's edge are kept only when no other is left: there the
    on-board camera sees mostly what lies beyond the bed, which the overhead image it is
    localised in does not show.
    """
    state = history[-1]
    disk = state.disks[plant_id]
    bed = state.placement.bed
    pts = list(candidates)
    leaf = list(on_leaf) if on_leaf is not None else [True] * len(pts)
    kept = [(p, ok) for p, ok in zip(pts, leaf, strict=True)
            if math.dist(p, disk.center_cm) <= disk.radius_cm - edge_margin_cm]
    inside = [(p, ok) for p, ok in kept
              if bed_margin_cm <= p[0] <= bed.width_cm - bed_margin_cm
              and bed_margin_cm <= p[1] <= bed.height_cm - bed_margin_cm]
    kept = inside or kept
    if not kept:
        return None
    shrinking = []
    for other in state.plants:
        if other.id == plant_id or not state.stages[other.id].visible:
            continue
        od = state.disks[other.id]
        gap = math.dist(od.center_cm, disk.center_cm) - od.radius_cm - disk.radius_cm
        if gap > neighbour_radius_cm:
            continue
        slope = radius_trend_cm_per_day(history, other.id, trend_days)
        if slope is not None and slope < -min_shrink_cm_per_day:
            shrinking.append((slope, other.id, od))
    if shrinking:
        slope, oid, od = min(shrinking)
        p, _ = min(kept, key=lambda t: math.dist(t[0], od.center_cm))
        return PrunePoint(p, f"closest to {oid}, shrinking fastest ({slope:+.2f} cm/day"
                             f" over {trend_days} days)", len(pts))
    on = [p for p, ok in kept if ok] or [p for p, _ in kept]
    p = min(on, key=lambda q: math.dist(q, disk.center_cm))
    return PrunePoint(p, "no shrinking neighbour: nearest the centre on a leaf", len(pts))


class PrunePointCard(BaseModel):
    """What a prune-point heatmap model expects and produces."""

    model_config = ConfigDict(extra="allow")
    name: str
    onnx: OnnxIO
    crop_px: int = Field(ge=16)
    crop_radii: float = Field(gt=0)
    normalisation: Normalisation
    heatmap_sigma_px: float = Field(gt=0)
    threshold: float = Field(gt=0, lt=1)
    suppress_px: int = Field(ge=1)


class PrunePointModel:
    """The learned leaf-centre heatmap network (ONNX) with its card."""

    def __init__(self, session, card: PrunePointCard, path: Path) -> None:
        self.session, self.card, self.path = session, card, path

    @classmethod
    def load(cls, path: str | Path = DEFAULT_PRUNEPOINT_MODEL,
             card_path: str | Path | None = None) -> PrunePointModel:
        path = Path(path)
        card = load_card(Path(card_path) if card_path else path.with_suffix(".json"),
                         PrunePointCard)
        if not math.isclose(card.crop_radii, CROP_RADII):
            raise ModelError(f"model card of {path}: crops of {card.crop_radii} radii, this"
                             f" build cuts {CROP_RADII}")
        session = open_session(path)
        check_io(session, path, card.onnx.input, card.onnx.output, 3)
        model = cls(session, card, path)
        out = model.heatmap(np.zeros((card.crop_px, card.crop_px, 3), np.uint8))
        if out.shape != (card.crop_px, card.crop_px):
            raise ModelError(f"model {path} gives a heatmap of shape {out.shape}")
        return model

    def heatmap(self, crop_bgr: np.ndarray) -> np.ndarray:
        rgb = cv2.cvtColor(crop_bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / 255
        x = (rgb - np.array(self.card.normalisation.mean, np.float32)) / np.array(
            self.card.normalisation.std, np.float32)
        out = self.session.run([self.card.onnx.output],
                               {self.card.onnx.input: x.transpose(2, 0, 1)[None]})[0]
        return out[0, 0]

    def candidates(self, crop: PlantCrop) -> list[tuple[float, float]]:
        """Leaf centres (bed cm) found in a plant crop, on the plant's mask."""
        h = self.heatmap(crop.image_bgr)
        s = self.card.heatmap_sigma_px
        pts = extract_points(h, crop.mask, threshold=self.card.threshold,
                             suppress_px=self.card.suppress_px, peak_mass=2 * math.pi * s * s)
        return [crop.px_to_cm(c, r) for c, r in pts]
