"""The gantry in mm, with soft limits: what the pruning tools and the application move.

Coordinates are FarmBot's, in mm: x and y from 0 at home, increasing into the bed; z is 0
at the top (home) and negative going down. A tool therefore works between the safe travel
height `z_safe_mm` (at or below 0) and the soil `z_soil_mm` (the most negative z allowed):

    z = 0            home (top of the Z axis)
    z = z_safe_mm    travel height: x / y moves with a tool on happen here
    z = z_soil_mm    the soil surface: no commanded z below it

Every commanded position is checked against the limits before anything is sent; a move
always sends all three axes (the firmware takes an axis left out as 0, which would drop
or raise the tool unasked).

Example::

    gantry = Gantry(link, GantryLimits(x_max_mm=2900, y_max_mm=1400, z_soil_mm=-450))
    await gantry.home()
    await gantry.travel_to(1200.0, 600.0, -300.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.farmbot.codec import Position
from drivers.farmbot.errors import AXES, LimitError, PositionMismatch, PositionUnknown
from drivers.farmbot.link import FarmbotLink
from drivers.farmbot.pins import PinMode, ValueMode


@dataclass(frozen=True)
class GantryLimits:
    """Soft limits of the gantry, mm (see the module docstring for the z convention)."""

    x_max_mm: float
    y_max_mm: float
    z_soil_mm: float
    z_safe_mm: float = 0.0
    x_min_mm: float = 0.0
    y_min_mm: float = 0.0

    def __post_init__(self) -> None:
        for name in ("x_max_mm", "y_max_mm", "z_soil_mm", "z_safe_mm", "x_min_mm", "y_min_mm"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"GantryLimits.{name} must be a finite number")
        if not self.x_min_mm < self.x_max_mm:
            raise ValueError("GantryLimits: x_min_mm must be below x_max_mm")
        if not self.y_min_mm < self.y_max_mm:
            raise ValueError("GantryLimits: y_min_mm must be below y_max_mm")
        if self.z_safe_mm > 0:
            raise ValueError("GantryLimits.z_safe_mm must be <= 0 (z is 0 at the top)")
        if not self.z_soil_mm < self.z_safe_mm:
            raise ValueError("GantryLimits.z_soil_mm must be below z_safe_mm (more negative)")

    def violations(self, x_mm: float, y_mm: float, z_mm: float) -> list[str]:
        """What is wrong with the target (x, y, z) mm; empty when it is inside the limits."""
        problems = []
        for axis, value, low, high in (
            ("x", x_mm, self.x_min_mm, self.x_max_mm),
            ("y", y_mm, self.y_min_mm, self.y_max_mm),
            ("z", z_mm, self.z_soil_mm, self.z_safe_mm),
        ):
            if not isinstance(value, int | float) or not math.isfinite(value):
                problems.append(f"{axis}={value!r} is not a finite number")
            elif not low <= value <= high:
                problems.append(f"{axis}={value:.2f} mm outside {low:.2f}..{high:.2f} mm")
        return problems

    def check(self, x_mm: float, y_mm: float, z_mm: float) -> None:
        """LimitError naming every axis out of bounds; nothing when the target is allowed."""
        problems = self.violations(x_mm, y_mm, z_mm)
        if problems:
            raise LimitError("target refused (soft limits): " + "; ".join(problems))


# A FarmBot Genesis's travel, as the service's configuration and every bring-up command
# take it by default: 3.2 m of x (the rack beside two 1.5 m bed halves), 1.5 m of y.
DEFAULT_LIMITS = GantryLimits(x_max_mm=3200.0, y_max_mm=1500.0, z_soil_mm=-450.0,
                              z_safe_mm=0.0)


class Gantry:
    """Moves, homing and pins of one FarmBot, over a started FarmbotLink.

    `require_known_position`: refuse moves until every axis is homed (or zeroed) since the
    last firmware reset or port loss (PositionUnknown). Leave it on for a real machine.
    """

    def __init__(
        self,
        link: FarmbotLink,
        limits: GantryLimits,
        *,
        require_known_position: bool = True,
    ) -> None:
        self.link = link
        self.limits = limits
        self.require_known_position = require_known_position

    @property
    def position_known(self) -> bool:
        """Whether X, Y and Z are established (homed) since the last reset or reconnect."""
        return self.link.position_known

    async def position(self) -> Position:
        """The firmware's position now (F82), mm."""
        return await self.link.get_position()

    async def move_to(
        self, x_mm: float, y_mm: float, z_mm: float, speed_pct: float = 100.0
    ) -> Position:
        """Move to (x, y, z) mm in a straight G00 (each axis at its own speed); the position.

        `speed_pct` (0-100] scales each axis's maximum speed. Raises LimitError (nothing
        sent) for a target outside the limits, PositionUnknown before homing, and
        PositionMismatch when the firmware ends somewhere else.
        """
        self.limits.check(x_mm, y_mm, z_mm)
        if not 0 < speed_pct <= 100:
            raise ValueError(f"speed_pct {speed_pct} outside (0, 100]")
        self._check_known()
        position = await self.link._move_abs(
            float(x_mm), float(y_mm), float(z_mm), speed_pct=speed_pct
        )
        target = (float(x_mm), float(y_mm), float(z_mm))
        if not self.link.reached(position, target):
            raise PositionMismatch(
                f"moved to {position} instead of X{x_mm:.2f} Y{y_mm:.2f} Z{z_mm:.2f}",
                target_mm=target,
                position_mm=position.as_tuple(),
            )
        return position

    async def move_by(
        self, dx_mm: float = 0.0, dy_mm: float = 0.0, dz_mm: float = 0.0, speed_pct: float = 100.0
    ) -> Position:
        """Move relative to the current position, mm (checked against the limits like move_to)."""
        self._check_known()
        here = self.link.position or await self.position()
        return await self.move_to(
            here.x_mm + dx_mm, here.y_mm + dy_mm, here.z_mm + dz_mm, speed_pct
        )

    async def travel_to(
        self, x_mm: float, y_mm: float, z_mm: float, speed_pct: float = 100.0
    ) -> Position:
        """Go to (x, y, z) the safe way: up to z_safe_mm, across, then down to z_mm.

        All three legs are checked before the first is sent.
        """
        self._check_known()
        here = self.link.position or await self.position()
        safe = self.limits.z_safe_mm
        legs = [(here.x_mm, here.y_mm, safe), (x_mm, y_mm, safe), (x_mm, y_mm, z_mm)]
        for leg in legs:
            self.limits.check(*leg)
        position = here
        for leg in legs:
            if not self.link.reached(position, leg):
                position = await self.move_to(*leg, speed_pct=speed_pct)
        return position

    async def home(self, axes: str = "zyx") -> Position:
        """Find home on `axes`, in that order (Z first lifts the tool); the position after."""
        for axis in axes:
            if axis not in AXES:
                raise ValueError(f"not an axis: {axis!r}")
        for axis in axes:
            await self.link.find_home(axis)
        return await self.position()

    async def read_pin(self, pin: int, *, analog: bool = False) -> int:
        """F42: 0/1, or 0-1023 with `analog` (e.g. a depth sensor on pin 54)."""
        return await self.link.read_pin(pin, ValueMode.ANALOG if analog else ValueMode.DIGITAL)

    async def write_pin(self, pin: int, value: int, *, analog: bool = False) -> None:
        """F41: 0/1, or PWM 0-255 with `analog`."""
        mode = ValueMode.ANALOG if analog else ValueMode.DIGITAL
        await self.link.write_pin(pin, value, mode)

    async def set_pin_mode(self, pin: int, mode: PinMode) -> None:
        """F43: INPUT, OUTPUT or INPUT_PULLUP (the tool verification pin 63 wants PULLUP)."""
        await self.link.set_pin_mode(pin, mode)

    async def set_servo(self, pin: int, angle_deg: int) -> None:
        """F61: the servo on pin 4, 5, 6 or 11 to `angle_deg` (0-180)."""
        await self.link.set_servo(pin, angle_deg)

    def emergency_stop(self) -> None:
        """Send `E` now, ahead of anything queued (see FarmbotLink.emergency_stop)."""
        self.link.emergency_stop()

    async def unlock(self) -> None:
        """Clear the e-stop (F09)."""
        await self.link.unlock()

    def _check_known(self) -> None:
        if self.require_known_position and not self.link.position_known:
            missing = sorted(set(AXES) - self.link.known_axes)
            raise PositionUnknown(
                f"position of {', '.join(missing)} not established since the last reset or "
                f"reconnect: home first"
            )
