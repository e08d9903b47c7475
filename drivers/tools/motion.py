"""Tool-safe motion on top of the gantry: x/y only at the safe height, never with the shears
vertical.

Every move the tool sequences make goes through `SafeMotion`:

- `travel_xy(x, y)`: refuses (TravelRefused, nothing sent) while the shears are not stowed
  horizontal, then rises to GantryLimits.z_safe_mm before any x/y leg (Gantry.travel_to);
- `move_z(z)`: vertical only, x and y stay where they are;
- `rack_slide(dx, dy)`: the one horizontal move below the safe height, a short slide in or
  out of a rack slot, refused with the shears vertical.

Coordinates are gantry mm (z 0 at the top, negative below).
"""

from __future__ import annotations

from collections.abc import Callable

from drivers.farmbot.codec import Position
from drivers.farmbot.gantry import Gantry
from drivers.tools.errors import TravelRefused

MAX_SLIDE_MM = 300.0


class SafeMotion:
    """The gantry seen by the tools. `shears_stowed()` tells whether x/y travel is allowed."""

    def __init__(self, gantry: Gantry, shears_stowed: Callable[[], bool],
                 speed_pct: float = 100.0) -> None:
        self.gantry = gantry
        self.shears_stowed = shears_stowed
        self.speed_pct = speed_pct

    @property
    def z_safe_mm(self) -> float:
        """The travel height, mm."""
        return self.gantry.limits.z_safe_mm

    async def here(self) -> Position:
        """The last known position (asks the firmware when there is none)."""
        return self.gantry.link.position or await self.gantry.position()

    def check_travel(self) -> None:
        """TravelRefused while the shears may be vertical."""
        if not self.shears_stowed():
            raise TravelRefused("x/y travel refused: the shears are not stowed horizontal")

    async def travel_xy(self, x_mm: float, y_mm: float, speed_pct: float | None = None) -> Position:
        """Up to the safe height, across to (x, y), staying at the safe height."""
        self.check_travel()
        return await self.gantry.travel_to(x_mm, y_mm, self.z_safe_mm,
                                           speed_pct=speed_pct or self.speed_pct)

    async def move_z(self, z_mm: float, speed_pct: float | None = None) -> Position:
        """Straight up or down to `z_mm` at the current x, y."""
        here = await self.here()
        return await self.gantry.move_to(here.x_mm, here.y_mm, z_mm,
                                         speed_pct=speed_pct or self.speed_pct)

    async def raise_to_safe(self) -> Position:
        """Straight up to the safe height."""
        return await self.move_z(self.z_safe_mm)

    async def rack_slide(self, dx_mm: float, dy_mm: float, speed_pct: float) -> Position:
        """A short horizontal slide at the current height (in or out of a rack slot)."""
        self.check_travel()
        if (dx_mm**2 + dy_mm**2) ** 0.5 > MAX_SLIDE_MM:
            raise TravelRefused(f"rack slide ({dx_mm:.0f}, {dy_mm:.0f}) mm is longer than "
                                f"{MAX_SLIDE_MM:.0f} mm")
        here = await self.here()
        return await self.gantry.move_to(here.x_mm + dx_mm, here.y_mm + dy_mm, here.z_mm,
                                         speed_pct=speed_pct)
