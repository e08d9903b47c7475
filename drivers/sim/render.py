"""The twin's overhead camera: an image of the bed from a GardenState, with exact ground truth.

Pixel convention (as edge.garden.metrics.owner_map): pixel (row, col) is centred at
((col + 0.5) / px_per_cm_x, (row + 0.5) / px_per_cm_y) cm from the bed's origin corner; x runs
along the image columns, y along the rows.

Drawing: plants in order of height (ties: radius, then placement order), tallest last, so
taller plants occlude lower ones; within a plant, older (outer) leaves first. Each leaf is drawn
anti-aliased into the colour image and the SAME polygons without anti-aliasing into the label
and instance maps. Then leaf shading noise, soil texture, shadows (the canopy shifted away from
the sun, blurred, only where it falls on something lower) and the day's lighting are applied,
all vectorised.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import cv2
import numpy as np

import edge.tracking.labels as _labels
from drivers.sim.appearance import DrawnLeaf, GardenAppearance
from drivers.sim.styles import leaf_style
from drivers.sim.textures import DayLighting, textures
from edge.garden.state import Bed, Disk, GardenState, Placement, Plant
from edge.garden.types import plant_catalog

PX_PER_CM = 11.6
"""The paper's overhead camera scale, about 11.6 px/cm."""
PAPER_FULL_BED_PX = (3478, 1630)
"""The paper's crop of the whole 300 x 150 cm bed, (width, height) px: 11.59 px/cm along x and
10.87 px/cm along y (the crop is not square-pixelled at the bed's nominal size)."""
_SHIFT = 4  # sub-pixel bits for OpenCV drawing
_ONE = 1 << _SHIFT


@dataclass(frozen=True)
class LeafTruth:
    """A drawn leaf: its id, blade centre (cm, bed frame) and whether the image shows its own
    plant at that point (False when a taller plant covers it or it lies off the image)."""

    leaf_id: int
    center_cm: tuple[float, float]
    visible: bool


@dataclass(frozen=True, eq=False)
class OverheadFrame:
    """One overhead image and its exact ground truth.

    image_bgr: uint8 rows x cols x 3 (OpenCV's BGR). labels: uint8 rows x cols, 0 soil, else
    the catalog label id of the type on top. instances: int32 rows x cols, 0 soil, else the
    index + 1 of the plant on top in `plant_ids` (the state's placement order).
    background_bgr: the same image with no plants (lit, shadowed soil), for revealing soil in
    on-board views. disks: every plant's true disk (the state's). drawn_radius_cm: the largest
    distance from the disk centre of anything drawn for the plant (0 if nothing was drawn;
    never above the disk radius). leaves: each plant's drawn leaves with their centres.
    heights_cm: each plant's canopy height (for on-board parallax).
    """

    image_bgr: np.ndarray
    labels: np.ndarray
    instances: np.ndarray
    background_bgr: np.ndarray
    plant_ids: tuple[str, ...]
    type_names: tuple[str, ...]
    disks: Mapping[str, Disk]
    heights_cm: Mapping[str, float]
    drawn_radius_cm: Mapping[str, float]
    leaves: Mapping[str, tuple[LeafTruth, ...]]
    px_per_cm_x: float
    px_per_cm_y: float
    day: int
    lighting: DayLighting
    bed: Bed = field(default_factory=Bed)

    @property
    def px_per_cm(self) -> float:
        """The scale (px/cm) where x and y share it; ValueError for an anisotropic frame."""
        if not math.isclose(self.px_per_cm_x, self.px_per_cm_y, rel_tol=1e-9):
            raise ValueError(
                f"this frame has {self.px_per_cm_x:.4f} px/cm along x and {self.px_per_cm_y:.4f}"
                " along y: use px_per_cm_x / px_per_cm_y"
            )
        return self.px_per_cm_x

    @property
    def leaf_centres(self) -> dict[str, list[tuple[float, float]]]:
        """Each plant's drawn leaf-blade centres (cm, bed frame)."""
        return {pid: [leaf.center_cm for leaf in ls] for pid, ls in self.leaves.items()}

    def instance_id(self, plant_id: str) -> int:
        """The value of a plant's pixels in `instances`."""
        return self.plant_ids.index(plant_id) + 1

    def cm_to_px(self, x_cm: float, y_cm: float) -> tuple[float, float]:
        """Bed point (cm) to pixel coordinates (col, row), pixel centres at integers."""
        return (x_cm * self.px_per_cm_x - 0.5, y_cm * self.px_per_cm_y - 0.5)

    def px_to_cm(self, col: float, row: float) -> tuple[float, float]:
        """Pixel coordinates (col, row) to the bed point (cm)."""
        return ((col + 0.5) / self.px_per_cm_x, (row + 0.5) / self.px_per_cm_y)

    def label_rgb(self) -> np.ndarray:
        """The label map in the paper's colours (RGB, uint8 rows x cols x 3)."""
        return labels_to_rgb(self.labels)


# ----- label colours -----


# the tracker's conversions, under the twin's names
label_palette_rgb = _labels.label_palette_rgb
labels_to_rgb = _labels.ids_to_rgb
rgb_to_labels = _labels.rgb_to_ids


# ----- full bed -----


def combine_halves(
    left: GardenState, right: GardenState, prefixes: tuple[str, str] = ("L.", "R.")
) -> GardenState:
    """The whole bed as one GardenState: `right` shifted along x by the left half's width.

    Plant ids get the prefixes (the halves usually share a placement); the day is the left's.
    """
    lw = left.placement.bed.width_cm
    bed = Bed(lw + right.placement.bed.width_cm,
              max(left.placement.bed.height_cm, right.placement.bed.height_cm))
    plants, disks, stages, heights = [], {}, {}, {}
    for half, prefix, dx in ((left, prefixes[0], 0.0), (right, prefixes[1], lw)):
        for p in half.plants:
            pid = prefix + p.id
            plants.append(Plant(pid, p.type, (p.seed_cm[0] + dx, p.seed_cm[1])))
            d = half.disks[p.id]
            disks[pid] = Disk((d.center_cm[0] + dx, d.center_cm[1]), d.radius_cm)
            stages[pid] = half.stages[p.id]
            heights[pid] = half.height_cm(p.id)
    name = f"{left.placement.name or 'left'}+{right.placement.name or 'right'}"
    return GardenState(left.day, Placement(bed, tuple(plants), name), disks, stages, heights)


# ----- drawing -----


def _fixed(pts_cm: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """cm points to OpenCV fixed-point pixel coordinates (pixel centres at integers)."""
    q = np.empty(pts_cm.shape, np.float64)
    q[:, 0] = pts_cm[:, 0] * sx - 0.5
    q[:, 1] = pts_cm[:, 1] * sy - 0.5
    return np.round(q * _ONE).astype(np.int32)


def _draw_leaf(
    leaf: DrawnLeaf, label: int, instance: int, project: Callable[[np.ndarray], np.ndarray],
    px_per_cm: float, canvas: np.ndarray, alpha: np.ndarray, labels: np.ndarray,
    instances: np.ndarray,
) -> None:
    """Draw one leaf: anti-aliased into canvas and alpha, the same outlines without
    anti-aliasing into labels and instances. `project` maps cm points (n x 2) to OpenCV
    fixed-point pixels; `px_per_cm` sets the line widths."""
    s = px_per_cm
    aa, hard = cv2.LINE_AA, cv2.LINE_8
    pet_px = max(1, round(leaf.petiole_width_cm * s))
    for line in leaf.petioles:
        pts = [project(line)]
        cv2.polylines(labels, pts, False, label, pet_px, hard, _SHIFT)
        cv2.polylines(instances, pts, False, instance, pet_px, hard, _SHIFT)
        cv2.polylines(alpha, pts, False, 255, pet_px, aa, _SHIFT)
        cv2.polylines(canvas, pts, False, leaf.petiole_bgr, pet_px, aa, _SHIFT)
    for blade in leaf.blades:
        pts = [project(blade)]
        cv2.fillPoly(labels, pts, label, hard, _SHIFT)
        cv2.fillPoly(instances, pts, instance, hard, _SHIFT)
        cv2.fillPoly(alpha, pts, 255, aa, _SHIFT)
        cv2.fillPoly(canvas, pts, leaf.edge_bgr, aa, _SHIFT)
    for poly in leaf.mains:
        cv2.fillPoly(canvas, [project(poly)], leaf.main_bgr, aa, _SHIFT)
    for poly in leaf.highlights:
        cv2.fillPoly(canvas, [project(poly)], leaf.highlight_bgr, aa, _SHIFT)
    vein_px = leaf.vein_width_cm * s
    if vein_px >= 0.6:
        for i, line in enumerate(leaf.veins):
            thick = max(1, round(vein_px if i == 0 else 0.5 * vein_px))
            cv2.polylines(canvas, [project(line)], False, leaf.vein_bgr, thick, aa, _SHIFT)


def _light_and_shadow(
    instance_heights: np.ndarray, instances: np.ndarray, light: DayLighting,
    sx: float, sy: float,
) -> np.ndarray:
    """Illumination times shadow (float32 rows x cols): computed on a ~2 px/cm grid, resized."""
    rows, cols = instances.shape
    k = max(1, int(min(sx, sy) / 2.0))
    hmap = instance_heights[instances[k // 2 :: k, k // 2 :: k]]
    mult = shade_field(hmap, light, sx, sy, subsample=k,
                       canopy_heights_cm=instance_heights[1:])
    if mult.shape == (rows, cols):
        return mult
    return cv2.resize(mult, (cols, rows), interpolation=cv2.INTER_LINEAR)


def shade_field(hmap_cm: np.ndarray, light: DayLighting, px_per_cm_x: float,
                px_per_cm_y: float, rotation_deg: float = 0.0, subsample: int = 1,
                canopy_heights_cm: np.ndarray | None = None) -> np.ndarray:
    """Illumination times shadow (float32, the shape of `hmap_cm`: the height in cm of what
    each pixel shows, every `subsample`-th pixel of an image of px_per_cm) for an image
    whose +x axis is turned `rotation_deg` from the bed's.

    Shadows: for a few canopy heights h (quantiles of `canopy_heights_cm`, default: of the
    heights shown), everything at least h
    tall is shifted away from the sun by h / tan(elevation) and darkens what lies below it.
    """
    srows, scols = hmap_cm.shape
    mult = light.field(srows, scols)
    heights = hmap_cm if canopy_heights_cm is None else canopy_heights_cm
    visible_h = np.unique(heights[heights > 0])
    if light.shadow_strength > 0 and visible_h.size:
        levels = np.unique(np.quantile(visible_h, [0.25, 0.5, 0.75, 1.0]))
        shade = np.zeros_like(hmap_cm)
        az = math.radians(light.sun_azimuth_deg - rotation_deg)
        away = (-math.cos(az), -math.sin(az))
        cot = 1.0 / math.tan(math.radians(max(5.0, light.sun_elevation_deg)))
        for h in levels:
            caster = (hmap_cm >= h * 0.999).astype(np.float32)
            shift_cm = h * cot
            m = np.float32([[1, 0, away[0] * shift_cm * px_per_cm_x / subsample],
                            [0, 1, away[1] * shift_cm * px_per_cm_y / subsample]])
            cast = cv2.warpAffine(caster, m, (scols, srows), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            below = hmap_cm + 0.25 * h + 0.05 < h
            np.maximum(shade, cast * below, out=shade)
        soft_cm = 0.3 + 0.1 * float(levels.max())
        shade = cv2.GaussianBlur(
            shade, (0, 0), max(0.5, soft_cm * 0.5 * (px_per_cm_x + px_per_cm_y) / subsample))
        mult *= 1.0 - light.shadow_strength * shade
    return mult


def render_overhead(
    state: GardenState,
    appearance: GardenAppearance,
    *,
    day: int | None = None,
    px_per_cm: float = PX_PER_CM,
    size_px: tuple[int, int] | None = None,
    seed: int | None = None,
    lighting: DayLighting | None = None,
) -> OverheadFrame:
    """Render the overhead image of the state's bed and its ground truth.

    px_per_cm: the scale (px/cm) on both axes; size_px: (width, height) in px instead, which
    sets each axis's scale from the bed (e.g. PAPER_FULL_BED_PX for the whole bed). seed:
    soil texture and lighting (default: the appearance's seed). day: which day's lighting
    (default: the state's day). lighting: a DayLighting to use instead (e.g.
    DayLighting.neutral()).
    """
    bed = state.placement.bed
    if size_px is not None:
        cols, rows = int(size_px[0]), int(size_px[1])
        if cols <= 0 or rows <= 0:
            raise ValueError(f"image size must be positive, got {size_px}")
        sx, sy = cols / bed.width_cm, rows / bed.height_cm
    else:
        if not (math.isfinite(px_per_cm) and px_per_cm > 0):
            raise ValueError(f"px_per_cm must be > 0, got {px_per_cm}")
        sx = sy = float(px_per_cm)
        cols, rows = round(bed.width_cm * sx), round(bed.height_cm * sy)
    seed = appearance.seed if seed is None else seed
    day = state.day if day is None else day
    light = lighting if lighting is not None else DayLighting.for_day(seed, day)
    catalog = plant_catalog()

    labels = np.zeros((rows, cols), np.uint8)
    instances = np.zeros((rows, cols), np.int32)
    alpha = np.zeros((rows, cols), np.uint8)
    canvas = np.zeros((rows, cols, 3), np.uint8)

    def project(pts_cm: np.ndarray) -> np.ndarray:
        return _fixed(pts_cm, sx, sy)

    plants = state.plants
    ids = tuple(p.id for p in plants)
    heights = {p.id: state.height_cm(p.id) for p in plants}
    order = sorted(range(len(plants)),
                   key=lambda i: (heights[ids[i]], state.disks[ids[i]].radius_cm, i))
    drawn: dict[str, list[DrawnLeaf]] = {}
    drawn_radius: dict[str, float] = {}
    for i in order:
        p = plants[i]
        leaves = appearance.drawn_leaves(state, p.id)
        drawn[p.id] = leaves
        centre = state.disks[p.id].center_cm
        drawn_radius[p.id] = max((lf.max_distance_cm(centre) for lf in leaves), default=0.0)
        label = catalog.label_id(p.type)
        for leaf in leaves:
            _draw_leaf(leaf, label, i + 1, project, 0.5 * (sx + sy), canvas, alpha, labels,
                       instances)

    # leaf shading noise, per type amplitude
    tex = textures(seed, rows, cols, sx, sy)
    amp = np.zeros(len(catalog.types) + 1, np.float32)
    for t in catalog.types:
        amp[catalog.label_id(t.name)] = leaf_style(t.name).texture
    shading = amp[labels]
    shading *= tex.leaf_noise
    shading += 1.0

    inst_heights = np.zeros(len(plants) + 1, np.float32)
    for i, pid in enumerate(ids):
        inst_heights[i + 1] = heights[pid] if drawn[pid] else 0.0
    mult = _light_and_shadow(inst_heights, instances, light, sx, sy)

    # composite: leaves (premultiplied by their coverage) over the soil, then the light
    cv2.bitwise_and(canvas, canvas, dst=canvas, mask=(alpha > 0).view(np.uint8))
    a = alpha.astype(np.float32)
    a *= np.float32(-1.0 / 255.0)
    a += np.float32(1.0)  # 1 - coverage
    img = canvas.astype(np.float32)
    img *= shading[:, :, None]
    soil = tex.soil_bgr
    img += soil * (a * np.float32(light.soil_gain))[:, :, None]
    tint = np.float32(light.gain) * np.asarray(light.tint_bgr, np.float32)
    img *= mult[:, :, None]
    img *= tint
    # the same operations in the same order, so bare soil is bit-identical in both
    background = soil * np.float32(light.soil_gain)
    background *= mult[:, :, None]
    background *= tint
    image = np.clip(img, 0, 255, out=img).astype(np.uint8)
    background_u8 = np.clip(background, 0, 255, out=background).astype(np.uint8)

    truth: dict[str, tuple[LeafTruth, ...]] = {}
    for i, pid in enumerate(ids):
        out = []
        for leaf in drawn[pid]:
            col = math.floor(leaf.center_cm[0] * sx)
            row = math.floor(leaf.center_cm[1] * sy)
            on = 0 <= row < rows and 0 <= col < cols and instances[row, col] == i + 1
            out.append(LeafTruth(leaf.leaf_id, leaf.center_cm, bool(on)))
        truth[pid] = tuple(out)

    return OverheadFrame(
        image_bgr=image,
        labels=labels,
        instances=instances,
        background_bgr=background_u8,
        plant_ids=ids,
        type_names=tuple(p.type for p in plants),
        disks=MappingProxyType(dict(state.disks)),
        heights_cm=MappingProxyType(heights),
        drawn_radius_cm=MappingProxyType(drawn_radius),
        leaves=MappingProxyType(truth),
        px_per_cm_x=sx,
        px_per_cm_y=sy,
        day=day,
        lighting=light,
        bed=bed,
    )
