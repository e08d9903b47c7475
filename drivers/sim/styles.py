"""How each plant type looks from above: leaf shape, size, count, colours and texture.

The numbers are drawn from the look of the plants in the seed paper's garden (broad round
leaves for borage and kale, rosettes for the lettuces and radicchio, fine compound leaves for
cilantro, ...), not fitted to images. Colours are RGB (0..255); lengths are fractions of the
plant's disk radius or of the leaf's own length, as each field says.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from functools import cache

from edge.garden.types import plant_catalog

RGB = tuple[int, int, int]
Range = tuple[float, float]


class Shape(StrEnum):
    """Outline of a leaf blade along its axis (base to tip)."""

    OVAL = "oval"  # broadest in the middle (borage)
    OVATE = "ovate"  # broadest near the base (swiss chard)
    OBOVATE = "obovate"  # broadest near the tip (lettuces)
    ROUND = "round"  # blunt, nearly circular (radicchio)
    LANCEOLATE = "lanceolate"  # narrow spear (sorrel)
    LOBED = "lobed"  # deep lobes along the whole margin (arugula)
    LYRATE = "lyrate"  # a big terminal lobe, small lobes near the base (turnip)
    COMPOUND = "compound"  # a stalk carrying small lobed leaflets (cilantro)


class Cotyledon(StrEnum):
    """Shape of a seedling's two seed leaves."""

    KIDNEY = "kidney"  # brassicas: broad, notched
    OVAL = "oval"
    STRAP = "strap"  # long and narrow (cilantro, chard)


@dataclass(frozen=True)
class LeafStyle:
    """The look of one plant type.

    Leaf counts are per plant (the most a mature plant shows); `width_ratio` is blade width
    over leaf length; `petiole_frac` the stalk's share of the leaf length; `base_frac` where the
    leaf starts, as a fraction of the disk radius from the centre; `min_reach` how far the
    youngest (innermost) leaf reaches, as a fraction of the radius. `ruffle_*` wave the margin
    (amplitude as a fraction of the half-width, frequency in waves per blade); `lobes` and
    `lobe_depth` cut lobes into it. `rim_frac` is the share of the half-width drawn in the
    edge colour. `texture` is the amplitude of the fine shading noise (fraction of brightness).
    `veins_match_petiole` colours the veins like the plant's petioles (rainbow chard).
    """

    shape: Shape
    leaves: tuple[int, int]
    width_ratio: Range
    petiole_frac: Range
    base_frac: Range
    min_reach: float
    young_rgb: RGB
    mature_rgb: RGB
    edge_rgb: RGB | None
    vein_rgb: RGB
    petiole_rgbs: tuple[RGB, ...]
    cotyledon: Cotyledon
    ruffle_amp: float = 0.0
    ruffle_freq: float = 0.0
    lobes: int = 0
    lobe_depth: float = 0.0
    curvature: float = 0.1
    rim_frac: float = 0.12
    vein_pairs: int = 0
    midrib_frac: float = 0.02
    texture: float = 0.06
    veins_match_petiole: bool = False
    hue_jitter_deg: float = 6.0
    value_jitter: float = 0.08


_STYLES: dict[str, LeafStyle] = {
    "kale": LeafStyle(
        shape=Shape.OVAL, leaves=(10, 14), width_ratio=(0.45, 0.6), petiole_frac=(0.15, 0.25),
        base_frac=(0.02, 0.1), min_reach=0.55, young_rgb=(118, 168, 96),
        mature_rgb=(66, 104, 92), edge_rgb=(52, 86, 80), vein_rgb=(170, 196, 176),
        petiole_rgbs=((150, 180, 160),), cotyledon=Cotyledon.KIDNEY, ruffle_amp=0.16,
        ruffle_freq=11.0, curvature=0.12, vein_pairs=3, midrib_frac=0.035, texture=0.09,
    ),
    "turnip": LeafStyle(
        shape=Shape.LYRATE, leaves=(10, 14), width_ratio=(0.38, 0.5), petiole_frac=(0.12, 0.2),
        base_frac=(0.02, 0.1), min_reach=0.5, young_rgb=(128, 190, 84),
        mature_rgb=(78, 148, 58), edge_rgb=(64, 126, 48), vein_rgb=(170, 210, 150),
        petiole_rgbs=((160, 200, 140),), cotyledon=Cotyledon.KIDNEY, ruffle_amp=0.05,
        ruffle_freq=7.0, lobes=3, lobe_depth=0.55, vein_pairs=3, midrib_frac=0.03, texture=0.07,
    ),
    "borage": LeafStyle(
        shape=Shape.OVAL, leaves=(8, 12), width_ratio=(0.55, 0.7), petiole_frac=(0.05, 0.12),
        base_frac=(0.02, 0.12), min_reach=0.5, young_rgb=(140, 180, 100),
        mature_rgb=(90, 128, 80), edge_rgb=(78, 112, 72), vein_rgb=(120, 156, 104),
        petiole_rgbs=((130, 160, 110),), cotyledon=Cotyledon.OVAL, ruffle_amp=0.03,
        ruffle_freq=5.0, curvature=0.08, vein_pairs=3, midrib_frac=0.025, texture=0.13,
        hue_jitter_deg=4.0,
    ),
    "swiss_chard": LeafStyle(
        shape=Shape.OVATE, leaves=(9, 12), width_ratio=(0.45, 0.6), petiole_frac=(0.25, 0.35),
        base_frac=(0.02, 0.08), min_reach=0.55, young_rgb=(92, 150, 70),
        mature_rgb=(40, 98, 42), edge_rgb=(32, 82, 36), vein_rgb=(200, 60, 70),
        petiole_rgbs=((206, 40, 58), (232, 200, 60), (236, 232, 214), (236, 120, 40)),
        cotyledon=Cotyledon.STRAP, ruffle_amp=0.04, ruffle_freq=6.0, vein_pairs=3,
        midrib_frac=0.05, texture=0.1, veins_match_petiole=True,
    ),
    "arugula": LeafStyle(
        shape=Shape.LOBED, leaves=(14, 20), width_ratio=(0.3, 0.42), petiole_frac=(0.08, 0.15),
        base_frac=(0.0, 0.08), min_reach=0.45, young_rgb=(120, 180, 72),
        mature_rgb=(70, 140, 50), edge_rgb=(60, 124, 44), vein_rgb=(140, 190, 110),
        petiole_rgbs=((140, 180, 110),), cotyledon=Cotyledon.KIDNEY, lobes=5, lobe_depth=0.6,
        curvature=0.15, midrib_frac=0.025, texture=0.05,
    ),
    "radicchio": LeafStyle(
        shape=Shape.ROUND, leaves=(12, 16), width_ratio=(0.6, 0.8), petiole_frac=(0.05, 0.1),
        base_frac=(0.0, 0.05), min_reach=0.35, young_rgb=(104, 150, 72),
        mature_rgb=(132, 30, 58), edge_rgb=(110, 24, 48), vein_rgb=(232, 222, 222),
        petiole_rgbs=((236, 228, 226),), cotyledon=Cotyledon.OVAL, ruffle_amp=0.05,
        ruffle_freq=6.0, curvature=0.06, vein_pairs=3, midrib_frac=0.05, texture=0.06,
    ),
    "red_lettuce": LeafStyle(
        shape=Shape.OBOVATE, leaves=(14, 20), width_ratio=(0.55, 0.75),
        petiole_frac=(0.02, 0.06), base_frac=(0.0, 0.05), min_reach=0.35,
        young_rgb=(120, 156, 76), mature_rgb=(118, 120, 60), edge_rgb=(150, 46, 52),
        vein_rgb=(180, 200, 140), petiole_rgbs=((170, 200, 140),), cotyledon=Cotyledon.OVAL,
        ruffle_amp=0.14, ruffle_freq=13.0, curvature=0.05, rim_frac=0.4, midrib_frac=0.02,
        texture=0.07,
    ),
    "cilantro": LeafStyle(
        shape=Shape.COMPOUND, leaves=(16, 24), width_ratio=(0.85, 1.0),
        petiole_frac=(0.4, 0.5), base_frac=(0.0, 0.05), min_reach=0.4,
        young_rgb=(104, 170, 70), mature_rgb=(58, 138, 48), edge_rgb=(48, 120, 40),
        vein_rgb=(110, 170, 90), petiole_rgbs=((96, 150, 70),), cotyledon=Cotyledon.STRAP,
        lobes=3, lobe_depth=0.45, curvature=0.1, midrib_frac=0.015, texture=0.04,
    ),
    "green_lettuce": LeafStyle(
        shape=Shape.OBOVATE, leaves=(14, 20), width_ratio=(0.6, 0.8), petiole_frac=(0.02, 0.06),
        base_frac=(0.0, 0.05), min_reach=0.35, young_rgb=(160, 210, 110),
        mature_rgb=(138, 198, 80), edge_rgb=(120, 180, 66), vein_rgb=(196, 230, 160),
        petiole_rgbs=((190, 226, 150),), cotyledon=Cotyledon.OVAL, ruffle_amp=0.12,
        ruffle_freq=12.0, curvature=0.05, midrib_frac=0.025, texture=0.06,
    ),
    "sorrel": LeafStyle(
        shape=Shape.LANCEOLATE, leaves=(10, 14), width_ratio=(0.3, 0.4),
        petiole_frac=(0.2, 0.3), base_frac=(0.02, 0.1), min_reach=0.55,
        young_rgb=(110, 160, 70), mature_rgb=(60, 120, 46), edge_rgb=(50, 104, 40),
        vein_rgb=(130, 170, 100), petiole_rgbs=((150, 70, 60), (120, 160, 90)),
        cotyledon=Cotyledon.STRAP, curvature=0.08, midrib_frac=0.025, texture=0.05,
    ),
}


@cache
def leaf_style(type_name: str) -> LeafStyle:
    """The look of a plant type (raises UserError naming the types for an unknown one)."""
    plant_catalog().get(type_name)  # raises for unknown types
    try:
        return _STYLES[type_name]
    except KeyError:
        raise KeyError(f"plant type {type_name!r} has no leaf style in drivers.sim") from None


def full_size_radius_cm(type_name: str) -> float:
    """Radius (cm) at which a plant of the type shows all its leaves: 0.6 of its r_max."""
    return max(6.0, 0.6 * plant_catalog().get(type_name).r_max_cm)
