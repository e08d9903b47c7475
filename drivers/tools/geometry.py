"""Geometry of a cut: bed cm to gantry mm, the tool's orientation and the cutting height.

Bed to gantry: the garden model works in cm from the origin of a bed half; the gantry in
mm from its home. A bed half's origin lies at (origin_x_mm, origin_y_mm) in gantry
coordinates (the right half is offset along x), with the same axis directions::

    x_mm = origin_x_mm + 10 * x_cm        y_mm = origin_y_mm + 10 * y_cm

Orientation: a cut at the prune point p of a plant centred at c is made across the vector
v = p - c (the direction in which the plant grows there), so the blades' line is
orthogonal to v. The shears' cut angle is that line's angle in the x-y plane (degrees from
+x towards +y, folded into 0-180). Of the two rotary pruners, the one whose cutting axis is
closest to orthogonal to v (|cos| to v smallest) is chosen; a tie picks the x-cutter.

Height: the depth sensor sits on the Z carriage, `sensor_above_tip_mm` above the tool's tip.
At carriage height z_measure it reads d (cm) down to the canopy. The tip goes d + overshoot
below the sensor's height at measuring time:

    z_cut = z_measure + sensor_above_tip_mm - 10 * (d_cm + overshoot_cm)

clamped at the soil limit (GantryLimits.z_soil_mm), never above z_measure.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from drivers.tools.config import BedHalf
from drivers.tools.errors import ToolConfigError

Vector = tuple[float, float]


@dataclass(frozen=True)
class BedTransform:
    """Bed-half cm to gantry mm (see the module docstring): a pure translation and scale."""

    origin_x_mm: float
    origin_y_mm: float
    size_x_cm: float = 150.0
    size_y_cm: float = 150.0
    name: str = "bed"

    @classmethod
    def of(cls, name: str, half: BedHalf) -> BedTransform:
        """The transform of the configured bed half `name`."""
        return cls(half.origin_x_mm, half.origin_y_mm, half.size_x_cm, half.size_y_cm, name)

    def to_gantry_mm(self, point_cm: Sequence[float]) -> Vector:
        """(x, y) cm in the bed half -> (x, y) gantry mm; ValueError outside the half."""
        x_cm, y_cm = _pair(point_cm, "point_cm")
        if not (0 <= x_cm <= self.size_x_cm and 0 <= y_cm <= self.size_y_cm):
            raise ValueError(
                f"point ({x_cm:.1f}, {y_cm:.1f}) cm is outside bed half {self.name!r} "
                f"(0-{self.size_x_cm:g} x 0-{self.size_y_cm:g} cm)"
            )
        return (self.origin_x_mm + 10.0 * x_cm, self.origin_y_mm + 10.0 * y_cm)

    def to_bed_cm(self, point_mm: Sequence[float]) -> Vector:
        """(x, y) gantry mm -> (x, y) cm in the bed half (no range check)."""
        x_mm, y_mm = _pair(point_mm, "point_mm")
        return ((x_mm - self.origin_x_mm) / 10.0, (y_mm - self.origin_y_mm) / 10.0)


def growth_vector(center_cm: Sequence[float], point_cm: Sequence[float]) -> Vector:
    """point - centre, cm; ValueError when they coincide (no direction to cut across)."""
    cx, cy = _pair(center_cm, "plant_center_cm")
    px, py = _pair(point_cm, "point_cm")
    v = (px - cx, py - cy)
    if math.hypot(*v) < 1e-6:
        raise ValueError(
            f"prune point ({px:.2f}, {py:.2f}) cm is the plant centre: no cut direction"
        )
    return v


def shears_cut_angle_deg(center_cm: Sequence[float], point_cm: Sequence[float]) -> float:
    """The blades' line orthogonal to centre->point, degrees in [0, 180) from +x to +y."""
    vx, vy = growth_vector(center_cm, point_cm)
    angle = (math.degrees(math.atan2(vy, vx)) + 90.0) % 180.0
    return 0.0 if math.isclose(angle, 180.0) else angle


def rotary_cut_axis(center_cm: Sequence[float], point_cm: Sequence[float]) -> str:
    """"x" or "y": the rotary cutting axis closest to orthogonal to centre->point."""
    vx, vy = growth_vector(center_cm, point_cm)
    # |cos| between the x axis and v is |vx| / |v|, between the y axis and v |vy| / |v|.
    return "x" if abs(vx) <= abs(vy) else "y"


def orthogonality_deg(axis: str, center_cm: Sequence[float], point_cm: Sequence[float]) -> float:
    """Angle between a cutting axis ("x" / "y") and centre->point, degrees (90 = orthogonal)."""
    vx, vy = growth_vector(center_cm, point_cm)
    along = abs(vx) if axis == "x" else abs(vy)
    return math.degrees(math.acos(min(1.0, along / math.hypot(vx, vy))))


@dataclass(frozen=True)
class CutHeight:
    """The commanded tip height of a cut, mm, and whether the soil limit clamped it."""

    z_mm: float
    clamped_at_soil: bool
    wanted_z_mm: float


def cut_height(
    z_measure_mm: float,
    distance_cm: float,
    *,
    sensor_above_tip_mm: float,
    overshoot_cm: float,
    z_soil_mm: float,
) -> CutHeight:
    """Carriage z for the cut (see the module docstring), clamped to z_soil_mm..z_measure_mm."""
    wanted = z_measure_mm + sensor_above_tip_mm - 10.0 * (distance_cm + overshoot_cm)
    z = min(wanted, z_measure_mm)
    clamped = z < z_soil_mm
    return CutHeight(max(z, z_soil_mm), clamped, wanted)


def servo_angle_for_cut(cut_angle_deg: float, zero_deg: float, scale: float) -> float:
    """The cut-angle servo's degrees for a blade line at `cut_angle_deg`; error outside 0-180."""
    angle = zero_deg + scale * cut_angle_deg
    if not -1e-9 <= angle <= 180 + 1e-9:
        raise ToolConfigError(
            f"cut angle {cut_angle_deg:.1f} deg needs servo angle {angle:.1f}, outside 0-180: "
            f"check shears.angle_zero_deg and shears.angle_scale"
        )
    return min(max(angle, 0.0), 180.0)


def _pair(value: Sequence[float], name: str) -> Vector:
    try:
        x, y = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be two numbers (x, y), got {value!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return (x, y)
