"""Emulated tool hardware for the firmware emulator: the tool rack and the depth sensor.

Both attach to the emulator's pin bank (`drivers.farmbot.pins`), as the digital twin does:

- `RackTwin` wires the UTM verification pin: it follows the moves the firmware received
  and docks tools the way a real rack does (lower onto a tool, slide out: the tool comes
  with the UTM; slide in, rise: the tool stays in its slot). The pin reads 0 while a tool
  is on the UTM. Slots can be emptied (`take_out`) to make a mount fail.
- `attach_depth_sensor` wires an analog pin to a Sharp sensor model: the volts of the raw
  reading the calibration curve expects at the distance `distance_cm(position_mm)` gives.

What the valve and the rotary motor do is visible through the emulator's write hooks
(`emulator.pins.on_write(pin, hook)`), and the shears through its servo hooks.
Call everything in the emulator's event loop.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

from drivers.farmbot.codec import CodecError, ParsedCommand, parse_command
from drivers.farmbot.emulator import FirmwareEmulator
from drivers.farmbot.pins import ANALOG_MAX, SUPPLY_VOLTS
from drivers.tools.config import ToolSlot
from drivers.tools.depth import DepthCalibration

log = logging.getLogger(__name__)
DOCK_TOLERANCE_MM = 2.0
Position3 = tuple[float, float, float]


class RackTwin:
    """The rack and the UTM of an emulated FarmBot (see the module docstring).

    `in_slots`: the tools present in their slots at the start (default: all). `on_utm`: the
    tool on the UTM at the start (None: nothing).
    """

    def __init__(self, emulator: FirmwareEmulator, slots: dict[str, ToolSlot], *,
                 verification_pin: int = 63, in_slots: set[str] | None = None,
                 on_utm: str | None = None) -> None:
        self.emulator = emulator
        self.slots = dict(slots)
        self.verification_pin = verification_pin
        self.in_slot: dict[str, bool] = {n: (in_slots is None or n in in_slots) for n in slots}
        self.on_utm = on_utm
        if on_utm is not None:
            self.in_slot[on_utm] = False
        self.events: list[str] = []  # "mounted rotary_x", "returned rotary_x", in order
        self._seen = len(emulator.received)
        self._position: Position3 = emulator.position_mm
        self._detach = emulator.pins.attach_input(verification_pin, self._volts)

    def close(self) -> None:
        """Unwire the verification pin."""
        self._detach()

    def take_out(self, name: str) -> None:
        """Remove tool `name` from its slot (a mount of it then fails verification)."""
        self.in_slot[name] = False

    def _volts(self) -> float:
        self.update()
        return 0.0 if self.on_utm is not None else SUPPLY_VOLTS

    def update(self) -> None:
        """Follow the commands the firmware received since the last update."""
        lines = self.emulator.received[self._seen:]
        self._seen += len(lines)
        for line in lines:
            try:
                command = parse_command(line)
            except CodecError:
                continue
            target = self._target(command)
            if target is not None:
                self._moved(self._position, target)
                self._position = target

    def _target(self, command: ParsedCommand) -> Position3 | None:
        code = command.code
        x, y, z = self._position
        if code == "G00":
            return (command.get("X"), command.get("Y"), command.get("Z"))
        if code == "G28":
            return (0.0, 0.0, 0.0)
        if code in ("F11", "F14"):
            return (0.0, y, z)
        if code in ("F12", "F15"):
            return (x, 0.0, z)
        if code in ("F13", "F16"):
            return (x, y, 0.0)
        return None

    def _docked_at(self, p: Position3) -> str | None:
        for name, slot in self.slots.items():
            if (math.dist(p[:2], (slot.x_mm, slot.y_mm)) <= DOCK_TOLERANCE_MM
                    and abs(p[2] - slot.z_mm) <= DOCK_TOLERANCE_MM):
                return name
        return None

    def _moved(self, p: Position3, q: Position3) -> None:
        name = self._docked_at(p)
        if name is None:
            return
        horizontal = abs(q[2] - p[2]) < 0.5 and math.dist(p[:2], q[:2]) > DOCK_TOLERANCE_MM
        rising = q[2] > p[2] and math.dist(p[:2], q[:2]) < 0.5
        if horizontal and self.on_utm is None and self.in_slot[name]:
            self.on_utm, self.in_slot[name] = name, False
            self.events.append(f"mounted {name}")
        elif rising and self.on_utm == name and not self.in_slot[name]:
            self.on_utm, self.in_slot[name] = None, True
            self.events.append(f"returned {name}")


def attach_depth_sensor(
    emulator: FirmwareEmulator,
    pin: int,
    calibration: DepthCalibration,
    distance_cm: Callable[[Position3], float],
) -> Callable[[], None]:
    """Wire a Sharp sensor model to analog `pin`; returns the function that unwires it.

    `distance_cm(physical position mm)` is the distance from the sensor to the canopy; the
    pin gives the volts of the raw reading the calibration expects there (a distance of
    inf or beyond the curve reads 0).
    """

    def volts() -> float:
        cm = distance_cm(emulator.physical_position_mm)
        if not math.isfinite(cm) or cm <= 0:
            return 0.0
        raw = min(max(calibration.cm_to_raw(cm), 0.0), float(ANALOG_MAX))
        return raw / ANALOG_MAX * SUPPLY_VOLTS

    return emulator.pins.attach_input(pin, volts)
