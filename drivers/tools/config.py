"""Configuration of the pruning tools, the water nozzle, the depth sensor and the tool rack.

Pydantic models with `extra="forbid"`, units in the field names and bounds on every number,
self-contained so that the application can embed `ToolsConfig` in its TOML configuration.
Every output is either a Pi GPIO pin (driven through gpiozero) or a pin of the FarmBot
board (driven through the firmware, `F41` / `F61`), chosen by `kind`::

    [tools.rotary.motor]
    kind = "firmware"      # F41 on the FarmBot board
    pin = 48

    [tools.nozzle.valve]
    kind = "gpio"          # a relay on the Pi's BCM pin 17
    pin = 17

Coordinates: the garden works in cm from the origin of a bed half; the gantry in mm
(FarmBot's: z is 0 at the top, negative going down). `BedHalf` gives the origin of each
half in gantry mm. Servo angles are the servo's own degrees (0-180).

The defaults follow the paper's garden (the research code's FarmBot pins): rotary relay on
pin 48, water valve on pin 8, depth sensor on analog pin 54, shears servos on 5 (closing),
11 (cut angle) and 6 (tilt), tools in a rack on the west side (x near 0), 3.5 s of valve
for a 200 mL dose. Positions (slots, bed-half origins, tool and sensor offsets), the depth
curve and the flow are placeholders of the right order: measure them on the machine,
configure them, and mark each `measured = true` (`calibration_measured`, `flow_measured`):
until then a service on a real FarmBot does not move it (edge.app.commissioning).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

FIRMWARE_PIN_COUNT = 70  # pins 0-69 of an Arduino Mega / Farmduino
FIRMWARE_ANALOG_PINS = range(54, 70)  # A0-A15
FIRMWARE_SERVO_PINS = (4, 5, 6, 11)
GPIO_PIN_MAX = 27  # BCM numbering of the Pi's 40-pin header

GpioFactoryName = Literal["mock", "lgpio", "rpigpio", "pigpio", "native"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


# -- outputs and inputs ----------------------------------------------------------------------


class GpioOutput(_Model):
    """An on/off output (a relay) on a Pi GPIO pin, BCM numbering (gpiozero OutputDevice)."""

    kind: Literal["gpio"] = "gpio"
    pin: int = Field(ge=0, le=GPIO_PIN_MAX, description="BCM pin number")
    active_high: bool = Field(True, description="False for relay boards that switch on low")


class FirmwareOutput(_Model):
    """An on/off output on a FarmBot board pin, written with `F41 P<pin> V<0|1> M0`."""

    kind: Literal["firmware"] = "firmware"
    pin: int = Field(ge=0, lt=FIRMWARE_PIN_COUNT, description="board pin number (0-69)")
    active_high: bool = Field(True, description="must be true: see the validator")

    @field_validator("active_high")
    @classmethod
    def _on_at_one(cls, active_high: bool) -> bool:
        if not active_high:
            raise ValueError(
                "a firmware output must switch on at 1: the firmware writes 0 to every pin it "
                "wrote at an e-stop and starts at 0 after a reset, which would switch an "
                "active-low blade or valve on; wire the relay active-high, or drive it from "
                "a Pi GPIO pin (kind = \"gpio\", active_high = false)")
        return active_high


OutputConfig = Annotated[GpioOutput | FirmwareOutput, Field(discriminator="kind")]


class GpioServo(_Model):
    """A positional servo on a Pi GPIO pin (gpiozero AngularServo over 0-180 degrees)."""

    kind: Literal["gpio"] = "gpio"
    pin: int = Field(ge=0, le=GPIO_PIN_MAX, description="BCM pin number")
    min_pulse_ms: float = Field(1.0, gt=0, lt=5, description="pulse width at 0 degrees, ms")
    max_pulse_ms: float = Field(2.0, gt=0, lt=5, description="pulse width at 180 degrees, ms")
    frame_ms: float = Field(20.0, ge=5, le=50, description="PWM period, ms (50 Hz: 20)")

    @model_validator(mode="after")
    def _pulses(self) -> GpioServo:
        if not self.min_pulse_ms < self.max_pulse_ms < self.frame_ms:
            raise ValueError("need min_pulse_ms < max_pulse_ms < frame_ms")
        return self


class FirmwareServo(_Model):
    """A servo on a FarmBot servo header (pins 4, 5, 6, 11), set with `F61 P<pin> V<deg>`."""

    kind: Literal["firmware"] = "firmware"
    pin: int = Field(description="servo header pin: 4, 5, 6 or 11")

    @field_validator("pin")
    @classmethod
    def _servo_pin(cls, pin: int) -> int:
        if pin not in FIRMWARE_SERVO_PINS:
            raise ValueError(f"pin {pin} has no servo header (servo pins: {FIRMWARE_SERVO_PINS})")
        return pin


ServoConfig = Annotated[GpioServo | FirmwareServo, Field(discriminator="kind")]


class FirmwareAnalogInput(_Model):
    """An analog input of the FarmBot board (A0-A15 = pins 54-69), read with `F42 P<pin> M1`."""

    kind: Literal["firmware"] = "firmware"
    pin: int = Field(54, ge=FIRMWARE_ANALOG_PINS.start, lt=FIRMWARE_ANALOG_PINS.stop,
                     description="analog pin, 54-69")


class Mcp3008Input(_Model):
    """A channel of an MCP3008 10-bit ADC on the Pi's SPI bus (gpiozero MCP3008)."""

    kind: Literal["mcp3008"] = "mcp3008"
    channel: int = Field(0, ge=0, le=7)
    spi_port: int = Field(0, ge=0, le=1)
    spi_device: int = Field(0, ge=0, le=1, description="chip select, CE0 or CE1")
    clock_pin: int | None = Field(None, ge=0, le=GPIO_PIN_MAX,
                                  description="software SPI pins (all four, or none)")
    mosi_pin: int | None = Field(None, ge=0, le=GPIO_PIN_MAX)
    miso_pin: int | None = Field(None, ge=0, le=GPIO_PIN_MAX)
    select_pin: int | None = Field(None, ge=0, le=GPIO_PIN_MAX)

    @model_validator(mode="after")
    def _software_pins(self) -> Mcp3008Input:
        pins = (self.clock_pin, self.mosi_pin, self.miso_pin, self.select_pin)
        if any(p is not None for p in pins) and any(p is None for p in pins):
            raise ValueError("give all of clock_pin, mosi_pin, miso_pin, select_pin, or none")
        return self


AnalogInputConfig = Annotated[FirmwareAnalogInput | Mcp3008Input, Field(discriminator="kind")]


# -- geometry --------------------------------------------------------------------------------


class BedHalf(_Model):
    """Where a bed half's origin (0, 0) cm lies in gantry coordinates, mm; its size, cm.
    `measured`: the origin was measured on the machine (not a placeholder)."""

    origin_x_mm: float = Field(ge=-10_000, le=10_000)
    origin_y_mm: float = Field(ge=-10_000, le=10_000)
    size_x_cm: float = Field(150.0, gt=0, le=1000)
    size_y_cm: float = Field(150.0, gt=0, le=1000)
    measured: bool = Field(False, description="the origin was measured on this machine")


def _default_halves() -> dict[str, BedHalf]:
    return {
        "left": BedHalf(origin_x_mm=150.0, origin_y_mm=0.0),
        "right": BedHalf(origin_x_mm=1650.0, origin_y_mm=0.0),
    }


class ToolGeometry(_Model):
    """Where a tool's tip is, relative to the gantry's carriage point and the depth sensor.

    `tip_dx_mm`, `tip_dy_mm`: the tip's offset from the carriage's (x, y); the carriage goes
    to the prune point minus this offset. `sensor_above_tip_mm`: how far the tip hangs below
    the depth sensor's face (positive: the tip is lower than the sensor).
    """

    tip_dx_mm: float = Field(0.0, ge=-500, le=500)
    tip_dy_mm: float = Field(0.0, ge=-500, le=500)
    sensor_above_tip_mm: float = Field(0.0, ge=-500, le=1000)


class ToolSlot(_Model):
    """A slot of the tool rack, gantry mm.

    Mounting: travel at the safe height over (x_mm, y_mm), lower to z_mm (the UTM's magnet
    couples the tool), slide out by (pull_out_dx_mm, pull_out_dy_mm) at z_mm (the slot's
    open side), raise. Unmounting is the reverse: lower at the pulled-out point, slide in,
    raise (the rack holds the tool back). The slide is the only horizontal move made below
    the safe height, and it is made with the shears stowed.
    """

    x_mm: float = Field(ge=0)
    y_mm: float = Field(ge=0)
    z_mm: float = Field(le=0, description="docking height, mm (0 at the top, negative below)")
    pull_out_dx_mm: float = Field(100.0, ge=-300, le=300)
    pull_out_dy_mm: float = Field(0.0, ge=-300, le=300)
    speed_pct: float = Field(30.0, gt=0, le=100, description="speed of the docking moves")
    measured: bool = Field(False, description="the slot was measured on this machine")


# -- parts -----------------------------------------------------------------------------------


class RotaryVariant(_Model):
    """One rotary pruner: the axis its blades cut along, its rack slot and its geometry."""

    cut_axis: Literal["x", "y"]
    slot: ToolSlot
    geometry: ToolGeometry = ToolGeometry(sensor_above_tip_mm=80.0)


def _default_rotary_variants() -> dict[str, RotaryVariant]:
    return {
        "rotary_y": RotaryVariant(cut_axis="y", slot=ToolSlot(x_mm=20.0, y_mm=250.0, z_mm=-350.0)),
        "rotary_x": RotaryVariant(cut_axis="x", slot=ToolSlot(x_mm=20.0, y_mm=400.0, z_mm=-350.0)),
    }


class RotaryConfig(_Model):
    """The rotary pruner: one relay-switched motor, two tools that cut along x and y."""

    motor: OutputConfig = FirmwareOutput(pin=48)
    variants: dict[str, RotaryVariant] = Field(default_factory=_default_rotary_variants)
    spin_up_s: float = Field(0.5, ge=0, le=10, description="motor on before lowering, s")
    cut_speed_pct: float = Field(50.0, gt=0, le=100, description="z speed into the canopy")
    return_after_cut: bool = Field(False, description="put the tool back in its slot after a cut")
    motor_max_on_s: float = Field(60.0, ge=1, le=600,
                                  description="the longest the motor may run (firmware pin "
                                              "guard or GPIO timer), s")
    motor_pin_guard: int = Field(2, ge=1, le=5, description="firmware pin guard used (1-5)")

    @model_validator(mode="after")
    def _one_per_axis(self) -> RotaryConfig:
        axes = sorted(v.cut_axis for v in self.variants.values())
        if axes != ["x", "y"]:
            raise ValueError(f"need exactly one rotary variant per cut axis x and y, got {axes}")
        return self


class ShearsConfig(_Model):
    """The shears on their gimbal: tilt and cut-angle servos, a continuous closing servo.

    The cut-angle servo turns the blades' line to `cut_angle_deg` (0-180, measured in the
    gantry's x-y plane from +x towards +y) at servo angle
    `angle_zero_deg + angle_scale * cut_angle_deg`. The closing servo winds the cable at
    `close_speed` (-1..1, the sign picks the winding direction) for `close_s`, then unwinds
    at the opposite speed for `reopen_s` so the spring opens the shears.
    """

    tilt: ServoConfig = FirmwareServo(pin=6)
    angle: ServoConfig = FirmwareServo(pin=11)
    closer: ServoConfig = FirmwareServo(pin=5)
    tilt_stowed_deg: float = Field(0.0, ge=0, le=180, description="shears horizontal")
    tilt_cutting_deg: float = Field(90.0, ge=0, le=180, description="shears vertical")
    angle_zero_deg: float = Field(0.0, ge=0, le=180)
    angle_scale: float = Field(1.0, ge=-1.0, le=1.0)
    angle_stowed_deg: float = Field(90.0, ge=0, le=180, description="cut-angle servo when stowed")
    close_speed: float = Field(1.0, ge=-1, le=1)
    close_s: float = Field(5.5, gt=0, le=30)
    reopen_s: float = Field(5.5, gt=0, le=30)
    settle_s: float = Field(0.3, ge=0, le=5, description="wait after a tilt or angle move, s")
    geometry: ToolGeometry = ToolGeometry(tip_dx_mm=0.0, tip_dy_mm=60.0, sensor_above_tip_mm=120.0)

    @model_validator(mode="after")
    def _checks(self) -> ShearsConfig:
        if self.close_speed == 0:
            raise ValueError("close_speed must not be 0 (the servo would not wind)")
        if self.angle_scale == 0:
            raise ValueError("angle_scale must not be 0")
        end = self.angle_zero_deg + self.angle_scale * 180.0
        if not -1e-9 <= end <= 180 + 1e-9:
            raise ValueError(
                f"angle_zero_deg + angle_scale * 180 = {end:.1f}: the cut-angle servo would "
                f"leave 0-180 degrees"
            )
        if math.isclose(self.tilt_stowed_deg, self.tilt_cutting_deg):
            raise ValueError("tilt_stowed_deg and tilt_cutting_deg must differ")
        return self


def _default_pairs() -> list[tuple[int, float]]:
    return [(688, 10.0), (368, 20.0), (285, 30.0), (240, 40.0), (199, 50.0)]


class DepthConfig(_Model):
    """The Sharp infrared distance sensor next to the UTM, pointing down.

    `calibration`: measured (raw reading 0-1023, distance cm) pairs; a curve
    distance = 1 / (a * raw + b) is fitted to them. Readings whose distance falls outside
    `min_cm`..`max_cm` are refused; one beyond `max_cm` (a low canopy under a high safe
    height) is measured again after lowering `descent_cm`, up to `max_descents` times.
    `sensor_dx_mm`, `sensor_dy_mm`: the sensor's offset from the carriage's (x, y): it is
    moved over the prune point to measure.
    """

    input: AnalogInputConfig = FirmwareAnalogInput(pin=54)
    calibration: list[tuple[int, float]] = Field(default_factory=_default_pairs, min_length=2)
    min_cm: float = Field(10.0, gt=0, le=200)
    max_cm: float = Field(40.0, gt=0, le=200)
    samples: int = Field(3, ge=1, le=25, description="readings per measurement (median)")
    max_fit_error_cm: float = Field(5.0, gt=0, le=50, description="worst pair misfit allowed")
    sensor_dx_mm: float = Field(0.0, ge=-500, le=500)
    sensor_dy_mm: float = Field(-50.0, ge=-500, le=500)
    max_descents: int = Field(2, ge=0, le=10,
                              description="a canopy beyond max_cm: lower this often and "
                                          "measure again")
    descent_cm: float = Field(15.0, gt=0, le=100, description="how far each descent lowers")
    calibration_measured: bool = Field(False, description="the pairs were measured with "
                                                          "this sensor")

    @model_validator(mode="after")
    def _checks(self) -> DepthConfig:
        if not self.min_cm < self.max_cm:
            raise ValueError(f"min_cm {self.min_cm} must be below max_cm {self.max_cm}")
        for raw, cm in self.calibration:
            if not 0 <= raw <= 1023:
                raise ValueError(f"calibration pair ({raw}, {cm}): raw reading outside 0-1023")
            if not 0 < cm <= 500:
                raise ValueError(f"calibration pair ({raw}, {cm}): distance must be 0-500 cm")
        if len({raw for raw, _ in self.calibration}) < 2:
            raise ValueError("calibration needs at least two different raw readings")
        return self


class NozzleConfig(_Model):
    """The water nozzle: a valve output, its flow, and the longest it may stay open.

    A dose of `dose_ml` opens the valve for dose_ml / flow_ml_per_s seconds. The valve is
    never open longer than `valve_max_open_s`: on a firmware pin the firmware's pin guard
    closes it (whole seconds, rounded down), on a GPIO pin a timer thread does. With a
    `slot`, the nozzle is a UTM tool mounted from the rack; without one it is fixed.
    """

    valve: OutputConfig = FirmwareOutput(pin=8)
    flow_ml_per_s: float = Field(200.0 / 3.5, gt=0, le=10_000)
    valve_max_open_s: float = Field(10.0, ge=1, le=600)
    pin_guard: int = Field(1, ge=1, le=5, description="firmware pin guard used (1-5)")
    dose_ml: float = Field(200.0, gt=0, le=10_000, description="default dose per plant")
    dose_z_mm: float = Field(-100.0, le=0, description="nozzle height while watering, mm")
    slot: ToolSlot | None = ToolSlot(x_mm=20.0, y_mm=100.0, z_mm=-350.0)
    geometry: ToolGeometry = ToolGeometry()
    flow_measured: bool = Field(False, description="flow_ml_per_s was measured (a dose into "
                                                   "a measuring cup)")

    @model_validator(mode="after")
    def _checks(self) -> NozzleConfig:
        if self.dose_ml / self.flow_ml_per_s > self.valve_max_open_s:
            raise ValueError(
                f"dose_ml {self.dose_ml} needs {self.dose_ml / self.flow_ml_per_s:.1f} s at "
                f"{self.flow_ml_per_s:.1f} mL/s, longer than valve_max_open_s "
                f"{self.valve_max_open_s}"
            )
        return self


class ToolsConfig(_Model):
    """Everything under drivers.tools: parts, rack, bed halves and the GPIO pin factory.

    `gpio_factory`: the gpiozero pin factory for GPIO parts ("mock" in tests and on a
    laptop, "lgpio" on a Pi); None takes GPIOZERO_PIN_FACTORY or gpiozero's default.
    """

    gpio_factory: GpioFactoryName | None = None
    tool_verification_pin: int = Field(63, ge=0, lt=FIRMWARE_PIN_COUNT,
                                       description="UTM pin (INPUT_PULLUP, 0 = mounted)")
    cut_overshoot_cm: float = Field(5.0, ge=0, le=30, description="cut this far below d")
    travel_speed_pct: float = Field(100.0, gt=0, le=100)
    halves: dict[str, BedHalf] = Field(default_factory=_default_halves, min_length=1)
    rotary: RotaryConfig = RotaryConfig()
    shears: ShearsConfig = ShearsConfig()
    depth: DepthConfig = DepthConfig()
    nozzle: NozzleConfig = NozzleConfig()

    @model_validator(mode="after")
    def _checks(self) -> ToolsConfig:
        used: dict[tuple[str, int], str] = {}

        def claim(where: str, kind: str, pin: int) -> None:
            bus = "gpio" if kind == "gpio" else "firmware"
            key = (bus, pin)
            if key in used:
                raise ValueError(f"{where}: {bus} pin {pin} is already used by {used[key]}")
            used[key] = where

        claim("rotary.motor", self.rotary.motor.kind, self.rotary.motor.pin)
        claim("nozzle.valve", self.nozzle.valve.kind, self.nozzle.valve.pin)
        for name in ("tilt", "angle", "closer"):
            servo = getattr(self.shears, name)
            claim(f"shears.{name}", servo.kind, servo.pin)
        if isinstance(self.depth.input, FirmwareAnalogInput):
            claim("depth.input", "firmware", self.depth.input.pin)
        claim("tool_verification_pin", "firmware", self.tool_verification_pin)
        if (self.rotary.motor.kind == self.nozzle.valve.kind == "firmware"
                and self.rotary.motor_pin_guard == self.nozzle.pin_guard):
            raise ValueError(f"rotary.motor_pin_guard and nozzle.pin_guard are both "
                             f"{self.nozzle.pin_guard}: each output needs its own pin guard")
        slots = {name: v.slot for name, v in self.rotary.variants.items()}
        if self.nozzle.slot is not None:
            if "nozzle" in slots:
                raise ValueError("a rotary variant may not be called 'nozzle'")
            slots["nozzle"] = self.nozzle.slot
        seen: dict[tuple[float, float], str] = {}
        for name, slot in slots.items():
            key = (round(slot.x_mm, 1), round(slot.y_mm, 1))
            if key in seen:
                raise ValueError(f"tool slots {seen[key]} and {name} are at the same place")
            seen[key] = name
        return self

    def slots(self) -> dict[str, ToolSlot]:
        """The rack's slots by tool name (rotary variants, and the nozzle if it has one)."""
        found = {name: v.slot for name, v in self.rotary.variants.items()}
        if self.nozzle.slot is not None:
            found["nozzle"] = self.nozzle.slot
        return found
