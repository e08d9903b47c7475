"""Wire a `GardenWorld` to an emulated FarmBot so the tools act on the world through the
wire, as on the real machine: nothing here is told *what* the application meant to do.

- The depth sensor (an analog firmware pin) reads the distance from its face to the
  world's canopy under it: face height above the soil, (carriage z - z_soil) / 10 cm plus
  the mounted tool's `sensor_above_tip_mm`, minus the tallest plant there.
- The rotary pruner: while its motor pin is on, the lowest point the carriage stops at is
  where the blades went; when the motor goes off, the world is cut there ("rotary"), at the
  tip of the variant on the UTM.
- The shears: when the closing servo has wound the cable in the closing direction for at
  least 80 % of `close_s` with the shears tilted to cutting, the world is cut at the
  shears' tip ("shears").
- The nozzle: the valve's open time in firmware seconds times `flow_ml_per_s` is given to
  the world at the nozzle's tip. The valve is open from `F41 V1` to `F41 V0`: the host's
  wait plus one round trip of the link, which the emulator's time scale stretches (a
  0.3 ms round trip at 1000x adds 0.3 s, 17 mL, to a 200 mL dose).

The tip of a tool is at the soil when the carriage is at `z_soil_mm` (the gantry's soil
limit). A valve or motor on a Pi GPIO pin is followed through gpiozero's mock pins (its
pin state, on the firmware's clock; the active level is the pin's); the shears' servos on
GPIO are not followed (a warning says so). Everything runs in the emulator's event loop.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

from gpiozero.pins.mock import MockFactory

from drivers.farmbot.emulator import FirmwareEmulator
from drivers.farmbot.pins import PinWrite, ServoMove, ValueMode
from drivers.sim.world import GardenWorld
from drivers.tools.config import (
    FirmwareOutput,
    FirmwareServo,
    OutputConfig,
    ToolGeometry,
    ToolsConfig,
)
from drivers.tools.depth import DepthCalibration
from drivers.tools.emulation import RackTwin, attach_depth_sensor
from drivers.tools.geometry import BedTransform

log = logging.getLogger(__name__)
CLOSED_FRACTION = 0.8  # of close_s wound for the jaws to meet
TILT_TOLERANCE_DEG = 5.0

Position3 = tuple[float, float, float]


class WorldHookup:
    """The world of bed half `half` behind `emulator` (see the module docstring); `rack`
    tells which tool is on the UTM. `close()` unwires it."""

    def __init__(self, world: GardenWorld, emulator: FirmwareEmulator, tools: ToolsConfig, *,
                 half: str, z_soil_mm: float, rack: RackTwin | None = None,
                 pin_factory: Any = None) -> None:
        self.world = world
        self.pin_factory = pin_factory
        self.emulator = emulator
        self.tools = tools
        self.rack = rack
        self.z_soil_mm = z_soil_mm
        self.transform = BedTransform.of(half, tools.halves[half])
        self._unwire: list[Callable[[], None]] = []
        self._spinning = False
        self._lowest: Position3 | None = None
        self._winding_since: float | None = None
        self._valve_open: tuple[float, Position3] | None = None
        self._unwire.append(emulator.on_motion_end(self._stopped_at))

        self._watch_output(tools.rotary.motor, self._motor, "the rotary motor", "its cuts")
        closer = tools.shears.closer
        if isinstance(closer, FirmwareServo):
            self._unwire.append(emulator.pins.on_servo(closer.pin, self._closer))
        else:
            log.warning("twin: the shears' closing servo is on GPIO: its cuts are not simulated")
        self._watch_output(tools.nozzle.valve, self._valve, "the water valve", "its water")
        depth = tools.depth.input
        if depth.kind == "firmware":
            calibration = DepthCalibration.fit(list(tools.depth.calibration))
            self._unwire.append(attach_depth_sensor(emulator, depth.pin, calibration,
                                                    self.sensor_distance_cm))
        else:
            log.warning("twin: the depth sensor is on an MCP3008: it reads nothing")

    def _watch_output(self, output: OutputConfig, handler: Callable[[PinWrite, bool], None],
                      what: str, effect: str) -> None:
        active_high = output.active_high
        if isinstance(output, FirmwareOutput):
            self._unwire.append(self.emulator.pins.on_write(
                output.pin, lambda event: handler(event, active_high)))
            return
        factory = self.pin_factory
        if not isinstance(factory, MockFactory):
            log.warning("twin: %s is on GPIO without gpiozero's mock pins: %s are not "
                        "simulated", what, effect)
            return
        # gpiozero's mock pin records its changes; follow them on the firmware's clock
        pin = factory.pin(output.pin)
        original = pin._change_state

        def changed(value: bool) -> bool:
            done = bool(original(value))
            if done:
                handler(PinWrite(output.pin, int(bool(value)), ValueMode.DIGITAL, "gpio",
                                 self.emulator.now_s()), active_high)
            return done

        pin._change_state = changed
        self._unwire.append(lambda: setattr(pin, "_change_state", original))

    def close(self) -> None:
        """Unwire everything (idempotent)."""
        while self._unwire:
            self._unwire.pop()()

    # -- geometry ----------------------------------------------------------------------------

    def _tool_geometry(self) -> ToolGeometry:
        on_utm = self.rack.on_utm if self.rack is not None else None
        if on_utm in self.tools.rotary.variants:
            return self.tools.rotary.variants[on_utm].geometry
        if on_utm == "nozzle":
            return self.tools.nozzle.geometry
        return self.tools.shears.geometry

    def _bed_cm(self, x_mm: float, y_mm: float) -> tuple[float, float]:
        x, y = self.transform.to_bed_cm((x_mm, y_mm))
        return float(x), float(y)

    def _tip(self, position: Position3, geometry: ToolGeometry) -> tuple[tuple[float, float],
                                                                         float]:
        point = self._bed_cm(position[0] + geometry.tip_dx_mm, position[1] + geometry.tip_dy_mm)
        return point, (position[2] - self.z_soil_mm) / 10.0

    def sensor_distance_cm(self, position: Position3) -> float:
        """What the depth sensor sees from the carriage at `position` (mm): cm to the canopy."""
        depth = self.tools.depth
        if self.rack is not None:
            self.rack.update()
        face_cm = (position[2] - self.z_soil_mm) / 10.0 + \
            self._tool_geometry().sensor_above_tip_mm / 10.0
        under = self._bed_cm(position[0] + depth.sensor_dx_mm, position[1] + depth.sensor_dy_mm)
        return face_cm - self.world.canopy_height_cm(under)

    # -- events ------------------------------------------------------------------------------

    def _stopped_at(self, position: Position3) -> None:
        if self._spinning and (self._lowest is None or position[2] < self._lowest[2]):
            self._lowest = position

    def _motor(self, event: PinWrite, active_high: bool) -> None:
        on = bool(event.value) == active_high
        if on and not self._spinning:
            self._spinning, self._lowest = True, None
            if self.rack is not None:
                self.rack.update()
            return
        if not on and self._spinning:
            self._spinning = False
            here = self.emulator.physical_position_mm
            lowest = self._lowest if self._lowest is not None and \
                self._lowest[2] <= here[2] else here
            self._lowest = None
            point, tip_cm = self._tip(lowest, self._tool_geometry())
            self.world.cut("rotary", point, tip_cm)

    def _closer(self, event: ServoMove) -> None:
        shears = self.tools.shears
        speed = 0.0 if event.angle_deg is None else (event.angle_deg - 90) / 90.0
        closing = speed != 0 and math.copysign(1.0, speed) == math.copysign(1.0,
                                                                            shears.close_speed)
        if closing:
            if self._winding_since is None:
                self._winding_since = event.firmware_time_s
            return
        if self._winding_since is None:
            return
        wound_s = event.firmware_time_s - self._winding_since
        self._winding_since = None
        if wound_s < CLOSED_FRACTION * shears.close_s:
            log.info("twin: the shears closed for %.2f s only: no cut", wound_s)
            return
        tilt = shears.tilt
        if isinstance(tilt, FirmwareServo):
            angle = self.emulator.pins.servo_angle(tilt.pin)
            if angle is None or abs(angle - shears.tilt_cutting_deg) > TILT_TOLERANCE_DEG:
                log.info("twin: the shears closed while not tilted to cut: no cut")
                return
        point, tip_cm = self._tip(self.emulator.physical_position_mm, shears.geometry)
        self.world.cut("shears", point, tip_cm)

    def _valve(self, event: PinWrite, active_high: bool) -> None:
        is_open = bool(event.value) == active_high
        if is_open and self._valve_open is None:
            self._valve_open = (event.firmware_time_s, self.emulator.physical_position_mm)
        elif not is_open and self._valve_open is not None:
            t0, where = self._valve_open
            self._valve_open = None
            dose_ml = max(0.0, event.firmware_time_s - t0) * self.tools.nozzle.flow_ml_per_s
            point, _ = self._tip(where, self.tools.nozzle.geometry)
            self.world.water(point, dose_ml)
