"""A persistent look for every plant: its leaves, generated once from a seed and the plant id.

Longer than 400 lines: the leaf model (generation, growth, cuts and regrowth) is one piece
of state per plant that every part of it changes.

Each plant gets a deterministic list of leaves (angle, where it starts and how far it reaches
as fractions of the disk radius, width, curvature, colour jitter, drawing order), so the same
plant looks the same day after day while it grows: leaf geometry scales with the disk radius,
and younger (inner) leaves appear as the plant grows. Seedlings (radius below
`YOUNG_RADIUS_CM`) show two pale cotyledons and their first true leaves; colours move from the
type's young colour to its mature one with size, and towards yellow-brown while wilting (the
paper's distribution shift between young and mature plants).

All geometry is in cm in the bed frame (x along the width, y along the depth). Every drawn
point lies inside the plant's disk: leaf outlines are pulled radially onto the disk's edge
where they would cross it, so a plant's drawn bounding disk is its `Disk`.

A cut removes the leaves whose blade centre lies inside the cut circle; the removal is
recorded and every later `drawn_leaves` omits them.
"""

from __future__ import annotations

import colorsys
import copy
import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from drivers.sim.styles import RGB, Cotyledon, LeafStyle, Shape, full_size_radius_cm, leaf_style
from edge.garden.state import Disk, GardenState, Plant, Stage

YOUNG_RADIUS_CM = 5.0
"""Below this radius a plant is a seedling: cotyledons show and colours are pale."""
MATURE_RADIUS_CM = 15.0
"""At and above this radius a plant has its mature colours and full margin detail."""
FIRST_LEAVES_RADIUS_CM = 1.5
"""True leaves appear from this radius on; smaller plants show only their cotyledons."""
COTYLEDON_ID_BASE = 1000
"""Leaf ids of the two cotyledons are COTYLEDON_ID_BASE and COTYLEDON_ID_BASE + 1."""
WILT_RGB: RGB = (164, 142, 72)
COTYLEDON_RGB: RGB = (176, 204, 112)
_GOLDEN_ANGLE_RAD = math.pi * (3.0 - math.sqrt(5.0))

WILT_BLEND = 0.45
"""How far a wilting plant's colours move towards WILT_RGB (0..1)."""

Polygon = np.ndarray  # (N, 2) float64, cm


@dataclass(frozen=True)
class Leaf:
    """One leaf of a plant, in units relative to the plant's disk.

    The leaf starts at `base_frac` of the radius from the centre along `angle_rad` (radians,
    from +x towards +y) and its tip reaches `reach_frac` of the radius (at most
    `max_reach_cm` for cotyledons, which stop growing). `width_ratio` is blade width over leaf
    length; `petiole_frac` the stalk's share of the leaf length; `curvature` bends the axis
    sideways (fraction of the length at the tip). Colours are RGB, jittered per leaf.
    `order` is the drawing order within the plant (lower first, so later leaves lie on top).
    """

    leaf_id: int
    order: int
    cotyledon: bool
    angle_rad: float
    base_frac: float
    reach_frac: float
    width_ratio: float
    petiole_frac: float
    curvature: float
    phases: tuple[float, float, float, float]
    young_rgb: RGB
    mature_rgb: RGB
    edge_young_rgb: RGB
    edge_mature_rgb: RGB
    max_reach_cm: float = math.inf


@dataclass(frozen=True)
class DrawnLeaf:
    """A leaf as drawn on one day: polygons and polylines in cm, colours BGR (0..255).

    `blades` are the outlines that make the plant's label and instance pixels; `mains` and
    `highlights` are nested inside them (edge colour shows between). `center_cm` is the centre
    of the leaf blade (for a compound leaf, of its terminal leaflet): the leaf-centre ground
    truth of the prune-point model.
    """

    leaf_id: int
    center_cm: tuple[float, float]
    blades: tuple[Polygon, ...]
    mains: tuple[Polygon, ...]
    highlights: tuple[Polygon, ...]
    veins: tuple[Polygon, ...]
    petioles: tuple[Polygon, ...]
    petiole_width_cm: float
    vein_width_cm: float
    edge_bgr: tuple[int, int, int]
    main_bgr: tuple[int, int, int]
    highlight_bgr: tuple[int, int, int]
    vein_bgr: tuple[int, int, int]
    petiole_bgr: tuple[int, int, int]

    def max_distance_cm(self, center_cm: tuple[float, float]) -> float:
        """Largest distance (cm) of any drawn point of the leaf from `center_cm`."""
        pts = np.concatenate([*self.blades, *self.petioles])
        return float(np.hypot(pts[:, 0] - center_cm[0], pts[:, 1] - center_cm[1]).max())


@dataclass(frozen=True)
class CutRecord:
    """One cut: the plant, the cut circle (centre and radius in cm, bed frame), the day of the
    state it was made on, and the ids of the leaves it removed."""

    plant_id: str
    point_cm: tuple[float, float]
    radius_cm: float
    day: int
    leaf_ids: tuple[int, ...]


@dataclass(frozen=True)
class _LocalLeaf:
    """A leaf's outlines in leaf-length units: base at the origin, axis along +x."""

    blades: tuple[np.ndarray, ...]
    mains: tuple[np.ndarray, ...]
    highlights: tuple[np.ndarray, ...]
    veins: tuple[np.ndarray, ...]
    petioles: tuple[np.ndarray, ...]
    centre: np.ndarray


def _lerp(a: Sequence[float], b: Sequence[float], t: float) -> tuple[float, float, float]:
    return (a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t)


def _scale_rgb(c: Sequence[float], k: float) -> tuple[float, float, float]:
    return (c[0] * k, c[1] * k, c[2] * k)


def _bgr(c: Sequence[float]) -> tuple[int, int, int]:
    """RGB floats to a BGR tuple of ints clipped to 0..255 (OpenCV's order)."""
    return tuple(int(min(255, max(0, round(v)))) for v in (c[2], c[1], c[0]))  # type: ignore[return-value]


def _jitter(rgb: RGB, dh: float, ds: float, dv: float) -> RGB:
    """Shift hue (fraction of a turn), saturation and value (multiplicative) of an RGB colour."""
    h, s, v = colorsys.rgb_to_hsv(*(c / 255.0 for c in rgb))
    r, g, b = colorsys.hsv_to_rgb((h + dh) % 1.0, min(1.0, max(0.0, s * (1 + ds))),
                                  min(1.0, max(0.0, v * (1 + dv))))
    return (round(r * 255), round(g * 255), round(b * 255))


def _profile(shape: Shape, t: np.ndarray) -> np.ndarray:
    """Half-width of a blade (0..1) at positions t in 0..1 from its base to its tip."""
    u = np.clip(t, 0.0, 1.0)
    if shape in (Shape.OVAL, Shape.COMPOUND):
        return np.sqrt(4 * u * (1 - u))
    if shape == Shape.OVATE:
        s = u**0.7
        return np.sqrt(4 * s * (1 - s))
    if shape == Shape.OBOVATE:
        s = u**1.6
        return (4 * s * (1 - s)) ** 0.35
    if shape == Shape.ROUND:
        return (4 * u * (1 - u)) ** 0.3
    if shape == Shape.LANCEOLATE:
        s = u**0.8
        return (4 * s * (1 - s)) ** 0.9
    if shape == Shape.LOBED:
        s = u**0.9
        return (4 * s * (1 - s)) ** 0.7
    if shape == Shape.LYRATE:
        s = u**1.4
        return (4 * s * (1 - s)) ** 0.5
    raise ValueError(f"unknown leaf shape {shape!r}")


@dataclass(frozen=True)
class _Margin:
    """How a blade's margin is cut and waved (see LeafStyle)."""

    shape: Shape
    ruffle_amp: float
    ruffle_freq: float
    lobes: int
    lobe_depth: float


def _half_widths(m: _Margin, t: np.ndarray, phase: float) -> np.ndarray:
    """Half-width (0..1) of one side of a blade at t, with lobes and ruffles."""
    w = _profile(m.shape, t)
    if m.lobes and m.lobe_depth > 0:
        bumps = 0.5 + 0.5 * np.cos(2 * math.pi * m.lobes * t + phase)
        if m.shape == Shape.LYRATE:
            envelope = np.clip((0.62 - t) / 0.62, 0.0, 1.0) ** 0.6
        elif m.shape == Shape.LOBED:
            envelope = np.clip((0.9 - t) / 0.25, 0.0, 1.0)
        else:
            envelope = np.ones_like(t)
        w = w * (1.0 - m.lobe_depth * bumps * envelope)
    if m.ruffle_amp > 0:
        w = w * (1.0 + m.ruffle_amp * np.sin(2 * math.pi * m.ruffle_freq * t + phase)
                 + 0.5 * m.ruffle_amp * np.sin(2 * math.pi * 2.3 * m.ruffle_freq * t + 2 * phase))
    return np.maximum(w, 0.0)


def _blade_local(
    m: _Margin,
    x0: float,
    x1: float,
    half_width: float,
    curvature: float,
    phases: tuple[float, float],
    t_lo: float = 0.0,
    t_hi: float = 1.0,
    width_scale: float = 1.0,
) -> np.ndarray:
    """Outline of a blade along the leaf axis from x0 to x1 (leaf-length units), (N, 2)."""
    n = int(min(90, 18 + 3 * m.ruffle_freq + 6 * m.lobes))
    t = t_lo + (t_hi - t_lo) * (0.5 - 0.5 * np.cos(np.linspace(0.0, math.pi, n)))
    x = x0 + (x1 - x0) * t
    y_axis = curvature * x**2
    left = y_axis + half_width * width_scale * _half_widths(m, t, phases[0])
    right = y_axis - half_width * width_scale * _half_widths(m, t, phases[1])
    return np.concatenate([np.stack([x, left], 1), np.stack([x, right], 1)[::-1]])


def _axis_local(x0: float, x1: float, curvature: float, n: int = 6) -> np.ndarray:
    x = np.linspace(x0, x1, n)
    return np.stack([x, curvature * x**2], 1)


def _rotate(pts: np.ndarray, angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return pts @ np.array([[c, s], [-s, c]])


class PlantAppearance:
    """The persistent look of one plant: its leaves, generated from a seed and the plant id."""

    def __init__(self, plant_id: str, type_name: str, seed: int = 0) -> None:
        if seed < 0:
            raise ValueError(f"appearance seed must be >= 0, got {seed}")
        self.plant_id = plant_id
        self.type_name = type_name
        self.style: LeafStyle = leaf_style(type_name)
        self.full_size_radius_cm = full_size_radius_cm(type_name)
        rng = np.random.default_rng(
            [seed, zlib.crc32(plant_id.encode()), zlib.crc32(type_name.encode())]
        )
        st = self.style
        self.petiole_rgb: RGB = st.petiole_rgbs[int(rng.integers(len(st.petiole_rgbs)))]
        n_max = int(rng.integers(st.leaves[0], st.leaves[1] + 1))
        n_outer = max(2, math.ceil(0.55 * n_max))
        theta0 = float(rng.uniform(0, 2 * math.pi))
        hue = st.hue_jitter_deg / 360.0
        leaves = []
        for i in range(n_max):
            if i < n_outer:
                reach = float(rng.uniform(0.94, 1.06))
            else:
                frac = (i - n_outer + 1) / max(1, n_max - n_outer)
                reach = 1.0 - (1.0 - st.min_reach) * frac + float(rng.uniform(-0.04, 0.04))
            dh, ds, dv = (float(rng.normal(0, hue)), float(rng.normal(0, 0.08)),
                          float(rng.normal(0, st.value_jitter)))
            edge = st.edge_rgb or _scale_rgb(st.mature_rgb, 0.8)
            edge_young = _lerp(_scale_rgb(st.young_rgb, 0.85), edge, 0.25)
            leaves.append(Leaf(
                leaf_id=i,
                order=i,
                cotyledon=False,
                angle_rad=theta0 + i * _GOLDEN_ANGLE_RAD + float(rng.normal(0, 0.12)),
                base_frac=float(rng.uniform(*st.base_frac)),
                reach_frac=reach,
                width_ratio=float(rng.uniform(*st.width_ratio)),
                petiole_frac=float(rng.uniform(*st.petiole_frac)),
                curvature=float(rng.uniform(-st.curvature, st.curvature)),
                phases=tuple(float(p) for p in rng.uniform(0, 2 * math.pi, 4)),  # type: ignore[arg-type]
                young_rgb=_jitter(st.young_rgb, dh, ds, dv),
                mature_rgb=_jitter(st.mature_rgb, dh, ds, dv),
                edge_young_rgb=_jitter(tuple(round(c) for c in edge_young), dh, ds, dv),  # type: ignore[arg-type]
                edge_mature_rgb=_jitter(tuple(round(c) for c in edge), dh, ds, dv),  # type: ignore[arg-type]
            ))
        self.leaves: tuple[Leaf, ...] = tuple(leaves)
        a = float(rng.uniform(0, 2 * math.pi))
        size_cm = float(rng.uniform(1.2, 2.0))
        cot_width = {Cotyledon.KIDNEY: 1.1, Cotyledon.OVAL: 0.55, Cotyledon.STRAP: 0.2}
        cots = []
        for k in range(2):
            dv = float(rng.normal(0, 0.06))
            col = _jitter(COTYLEDON_RGB, float(rng.normal(0, 0.01)), 0.0, dv)
            cots.append(Leaf(
                leaf_id=COTYLEDON_ID_BASE + k,
                order=-2 + k,
                cotyledon=True,
                angle_rad=a + k * math.pi + float(rng.normal(0, 0.15)),
                base_frac=0.03,
                reach_frac=1.0,
                width_ratio=cot_width[st.cotyledon] * float(rng.uniform(0.9, 1.1)),
                petiole_frac=0.15,
                curvature=float(rng.uniform(-0.05, 0.05)),
                phases=(0.0, 0.0, 0.0, 0.0),
                young_rgb=col,
                mature_rgb=col,
                edge_young_rgb=_jitter(col, 0.0, 0.0, -0.12),
                edge_mature_rgb=_jitter(col, 0.0, 0.0, -0.12),
                max_reach_cm=size_cm,
            ))
        self.cotyledons: tuple[Leaf, ...] = tuple(cots)
        self._local_cache: dict[tuple[int, float, bool], _LocalLeaf] = {}

    # ----- which leaves show at a size -----

    def visible_count(self, radius_cm: float) -> int:
        """Number of true leaves (oldest first) a plant of this radius (cm) shows."""
        n_max = len(self.leaves)
        if radius_cm < FIRST_LEAVES_RADIUS_CM:
            return 0
        grown = (radius_cm - FIRST_LEAVES_RADIUS_CM) / (
            self.full_size_radius_cm - FIRST_LEAVES_RADIUS_CM)
        return int(min(n_max, max(2, round(2 + (n_max - 2) * min(1.0, grown) ** 0.8))))

    def leaves_at(self, radius_cm: float) -> tuple[Leaf, ...]:
        """The leaves (cotyledons included) a plant of this radius shows, in drawing order,
        cut leaves included."""
        true = self.leaves[: self.visible_count(radius_cm)]
        cots = self.cotyledons if 0 < radius_cm < YOUNG_RADIUS_CM else ()
        return (*cots, *true)

    # ----- geometry and colour on a day -----

    def drawn_leaves(
        self, disk: Disk, stage: Stage, removed: frozenset[int] = frozenset()
    ) -> list[DrawnLeaf]:
        """The leaves as drawn for this disk and stage, in drawing order, without `removed`.

        Nothing is drawn for a plant that is not visible (germinating, dead) or has radius 0.
        """
        r_cm = disk.radius_cm
        if not stage.visible or r_cm <= 0:
            return []
        maturity = min(1.0, max(0.0, (r_cm - 3.0) / (MATURE_RADIUS_CM - 3.0)))
        wilting = stage == Stage.WILTING
        # margin detail grows with maturity; quantised so outlines can be cached per level
        detail = round(10 * (0.3 + 0.7 * maturity)) / 10
        shown = self.leaves_at(r_cm)
        has_true = any(not leaf.cotyledon for leaf in shown)
        return [
            self._draw_leaf(leaf, disk, self._local(leaf, detail, wilting), maturity, wilting,
                            has_true)
            for leaf in shown if leaf.leaf_id not in removed
        ]

    def _local(self, leaf: Leaf, detail: float, wilting: bool) -> _LocalLeaf:
        """A leaf's outlines in leaf-length units (base at the origin, axis along +x)."""
        key = (leaf.leaf_id, detail, wilting)
        got = self._local_cache.get(key)
        if got is not None:
            return got
        st = self.style
        if leaf.cotyledon:
            shape = {Cotyledon.KIDNEY: Shape.ROUND, Cotyledon.OVAL: Shape.OVAL,
                     Cotyledon.STRAP: Shape.LANCEOLATE}[st.cotyledon]
            margin = _Margin(shape, 0.0, 0.0, 0, 0.0)
        else:
            lobed = detail >= 0.4 or st.shape == Shape.COMPOUND
            margin = _Margin(st.shape, st.ruffle_amp * detail, st.ruffle_freq,
                             st.lobes if lobed else 0, st.lobe_depth * detail)
        p = leaf.petiole_frac
        hw = 0.5 * leaf.width_ratio * (0.85 if wilting else 1.0)
        c = leaf.curvature
        ph = leaf.phases
        blades: list[np.ndarray] = []
        mains: list[np.ndarray] = []
        highs: list[np.ndarray] = []
        veins: list[np.ndarray] = []
        if margin.shape == Shape.COMPOUND and not leaf.cotyledon:
            centre = self._compound_local(margin, p, hw, c, ph, blades, mains, highs, veins)
        else:
            blades.append(_blade_local(margin, p, 1.0, hw, c, ph[:2]))
            mains.append(_blade_local(margin, p, 1.0, hw, c, ph[:2], 0.03, 0.97,
                                      1.0 - st.rim_frac))
            highs.append(_blade_local(margin, p, 1.0, hw, c, ph[:2], 0.15, 0.85, 0.4))
            veins.append(_axis_local(p, p + 0.9 * (1 - p), c))
            for j in range(0 if leaf.cotyledon else st.vein_pairs):
                tj = (j + 1) / (st.vein_pairs + 1) * 0.8
                x_a, x_b = p + (1 - p) * tj, p + (1 - p) * min(1.0, tj + 0.12)
                w_b = 0.7 * hw * float(_profile(margin.shape, np.array([tj + 0.12]))[0])
                for side in (1.0, -1.0):
                    veins.append(np.array([[x_a, c * x_a**2], [x_b, c * x_b**2 + side * w_b]]))
            x_c = p + 0.5 * (1 - p)
            centre = np.array([x_c, c * x_c**2])
        got = _LocalLeaf(tuple(blades), tuple(mains), tuple(highs), tuple(veins),
                         (_axis_local(0.0, p + 0.02, c),), centre)
        self._local_cache[key] = got
        return got

    def _draw_leaf(
        self, leaf: Leaf, disk: Disk, local: _LocalLeaf, maturity: float, wilting: bool,
        has_true: bool,
    ) -> DrawnLeaf:
        st = self.style
        r_cm = disk.radius_cm
        cx, cy = disk.center_cm
        base_cm = leaf.base_frac * r_cm
        reach_cm = leaf.reach_frac * r_cm
        if leaf.cotyledon and has_true:
            reach_cm = min(reach_cm, leaf.max_reach_cm)
        length_cm = max(reach_cm - base_cm, 1e-3)
        angle = leaf.angle_rad
        ca, sa = math.cos(angle), math.sin(angle)
        rot = length_cm * np.array([[ca, sa], [-sa, ca]])
        origin = np.array([cx + base_cm * ca, cy + base_cm * sa])
        centre = np.array([cx, cy])
        r_in = r_cm * (1.0 - 1e-6)

        def place(pts_local: np.ndarray) -> np.ndarray:
            # to the bed frame, then pull anything beyond the disk radially onto its edge
            d = pts_local @ rot + (origin - centre)
            dist = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
            k = np.minimum(1.0, r_in / np.maximum(dist, 1e-12))
            return centre + d * k[:, None]

        main = _lerp(leaf.young_rgb, leaf.mature_rgb, maturity)
        edge = _lerp(leaf.edge_young_rgb, leaf.edge_mature_rgb, maturity)
        petiole_rgb = _lerp(_scale_rgb(leaf.young_rgb, 1.1), self.petiole_rgb, maturity)
        if st.veins_match_petiole:
            vein_target = petiole_rgb
        else:
            vein_target = _lerp(_scale_rgb(leaf.young_rgb, 1.2), st.vein_rgb, maturity)
        vein = _lerp(main, vein_target, 0.6)
        if leaf.cotyledon:
            vein = petiole_rgb = _scale_rgb(leaf.young_rgb, 1.08)
        highlight = _lerp(main, (255.0, 255.0, 235.0), 0.12)
        if wilting:
            main, edge, highlight, vein, petiole_rgb = (
                _lerp(col, WILT_RGB, WILT_BLEND) for col in (main, edge, highlight, vein,
                                                              petiole_rgb)
            )
        centre_cm = place(local.centre[None, :])[0]
        return DrawnLeaf(
            leaf_id=leaf.leaf_id,
            center_cm=(float(centre_cm[0]), float(centre_cm[1])),
            blades=tuple(place(b) for b in local.blades),
            mains=tuple(place(b) for b in local.mains),
            highlights=tuple(place(b) for b in local.highlights),
            veins=tuple(place(v) for v in local.veins),
            petioles=tuple(place(v) for v in local.petioles),
            petiole_width_cm=max(0.05, 0.035 * length_cm * (1.4 if st.midrib_frac > 0.04
                                                           else 1.0)),
            vein_width_cm=max(0.03, st.midrib_frac * length_cm),
            edge_bgr=_bgr(edge),
            main_bgr=_bgr(main),
            highlight_bgr=_bgr(highlight),
            vein_bgr=_bgr(vein),
            petiole_bgr=_bgr(petiole_rgb),
        )

    @staticmethod
    def _compound_local(
        margin: _Margin, p: float, hw: float, c: float, ph: tuple[float, float, float, float],
        blades: list[np.ndarray], mains: list[np.ndarray], highs: list[np.ndarray],
        veins: list[np.ndarray],
    ) -> np.ndarray:
        """Leaflets of a compound leaf (cilantro) in leaf-length units; returns the centre of
        the terminal leaflet. The stalk runs along the axis to x = p; leaflets fan out there and
        at a pair further down."""
        leaflet = _Margin(Shape.OVATE, 0.0, 0.0, max(1, margin.lobes), margin.lobe_depth)
        node = np.array([p, c * p**2])
        lower = np.array([0.6 * p, c * (0.6 * p) ** 2])
        # (origin, direction relative to the axis, length in leaf lengths)
        specs = [(node, 0.0, 1.0 - p), (node, 0.9, 0.75 * (1.0 - p)),
                 (node, -0.9, 0.75 * (1.0 - p)), (lower, 1.1, 0.45 * (1 - p)),
                 (lower, -1.1, 0.45 * (1 - p))]
        centre = node
        for k, (org, turn, size) in enumerate(specs):
            phases = (ph[k % 4], ph[(k + 1) % 4])
            local = [_blade_local(leaflet, 0.0, 1.0, hw, 0.0, phases),
                     _blade_local(leaflet, 0.0, 1.0, hw, 0.0, phases, 0.05, 0.95, 0.85),
                     _blade_local(leaflet, 0.0, 1.0, hw, 0.0, phases, 0.2, 0.8, 0.35)]
            axis_turn = turn + math.atan(2 * c * org[0])
            for dst, poly in zip((blades, mains, highs), local, strict=True):
                dst.append(org + size * _rotate(poly, axis_turn))
            tip = org + size * _rotate(np.array([[0.85, 0.0]]), axis_turn)[0]
            veins.append(np.stack([org, tip]))
            if k == 0:
                centre = org + size * _rotate(np.array([[0.5, 0.0]]), axis_turn)[0]
        return centre


TWIN_LOOKS_SEEDS = range(7_800_001, 7_810_001)
"""The appearance seeds of the twin service's gardens (the demo's included): cycle N looks
like seed 7_800_000 + N. The training tools refuse this range (tools/heldout.py), so the
garden the service and the demo show is never one a model learnt from."""


def twin_looks_seed(cycle: int) -> int:
    """The appearance seed of the twin's garden of cycle `cycle` (1..10000)."""
    seed = TWIN_LOOKS_SEEDS.start - 1 + cycle
    if seed not in TWIN_LOOKS_SEEDS:
        raise ValueError(f"twin garden cycle must lie in 1..{len(TWIN_LOOKS_SEEDS)},"
                         f" got {cycle}")
    return seed


class GardenAppearance:
    """The looks of all plants of a garden, generated lazily per plant from one seed, and the
    cuts made to them.

    The same (seed, plant id, type) always gives the same leaves, whichever garden or order
    they are asked for in.
    """

    def __init__(self, seed: int = 0, *, regrow_days: int | None = None) -> None:
        if seed < 0:
            raise ValueError(f"appearance seed must be >= 0, got {seed}")
        if regrow_days is not None and regrow_days < 1:
            raise ValueError(f"regrow_days must be >= 1 or None, got {regrow_days}")
        self.seed = seed
        # None: a cut leaf never comes back; else a new leaf grows in its place this many
        # days after the cut (the plant keeps producing leaves)
        self.regrow_days = regrow_days
        self._plants: dict[str, PlantAppearance] = {}
        self._removed: dict[str, dict[int, int]] = {}  # plant -> leaf id -> day it was cut
        self._cuts: list[CutRecord] = []

    def plant(self, plant: Plant) -> PlantAppearance:
        """The look of a plant (made on first use)."""
        look = self._plants.get(plant.id)
        if look is None:
            look = self._plants[plant.id] = PlantAppearance(plant.id, plant.type, self.seed)
        elif look.type_name != plant.type:
            raise ValueError(f"plant {plant.id!r} was {look.type_name!r}, now {plant.type!r}")
        return look

    def removed_leaf_ids(self, plant_id: str, day: int | None = None) -> frozenset[int]:
        """Ids of the leaves cut from a plant so far (on `day`, without those grown back)."""
        cut = self._removed.get(plant_id, {})
        if day is None or self.regrow_days is None:
            return frozenset(cut)
        return frozenset(i for i, on in cut.items() if day - on < self.regrow_days)

    @property
    def cuts(self) -> tuple[CutRecord, ...]:
        """Every cut made, in order."""
        return tuple(self._cuts)

    def drawn_leaves(self, state: GardenState, plant_id: str) -> list[DrawnLeaf]:
        """A plant's leaves as drawn in `state` (cut leaves omitted), in drawing order."""
        plant = state.placement.plant(plant_id)
        return self.plant(plant).drawn_leaves(
            state.disks[plant_id], state.stages[plant_id],
            self.removed_leaf_ids(plant_id, state.day),
        )

    def cut(
        self,
        state: GardenState,
        plant_id: str,
        point_cm: tuple[float, float],
        radius_cm: float,
    ) -> tuple[int, ...]:
        """Cut a plant: remove its leaves whose blade centre, as drawn in `state`, lies within
        `radius_cm` of `point_cm` (bed frame, cm). Returns the removed leaf ids (maybe none);
        later renders omit them."""
        if not (math.isfinite(radius_cm) and radius_cm >= 0):
            raise ValueError(f"cut radius must be a finite number >= 0 cm, got {radius_cm}")
        hit = tuple(
            leaf.leaf_id for leaf in self.drawn_leaves(state, plant_id)
            if math.dist(leaf.center_cm, point_cm) <= radius_cm
        )
        return self.remove(state, plant_id, point_cm, radius_cm, hit)

    def remove(
        self,
        state: GardenState,
        plant_id: str,
        point_cm: tuple[float, float],
        radius_cm: float,
        leaf_ids: Sequence[int],
    ) -> tuple[int, ...]:
        """Remove the given leaves of a plant (a cut at `point_cm` reaching `radius_cm`, cm,
        that took only these); recorded as a cut; returns the ids."""
        hit = tuple(int(i) for i in leaf_ids)
        self._removed.setdefault(plant_id, {}).update(dict.fromkeys(hit, state.day))
        self._cuts.append(CutRecord(plant_id, (float(point_cm[0]), float(point_cm[1])),
                                    float(radius_cm), state.day, hit))
        return hit

    def copy(self) -> GardenAppearance:
        """An independent copy (its cuts diverge from here)."""
        return copy.deepcopy(self)
