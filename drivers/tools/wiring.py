"""The wiring of the tools, the nozzle and the depth sensor, as a configuration gives it:
which part goes to which pin, how the code drives it, and the firmware pin guards."""

from __future__ import annotations

from drivers.tools.config import (
    FirmwareAnalogInput,
    FirmwareOutput,
    FirmwareServo,
    GpioOutput,
    GpioServo,
    Mcp3008Input,
    ToolsConfig,
)


def _output(part: object) -> tuple[str, str]:
    if isinstance(part, FirmwareOutput):
        return f"FarmBot board pin {part.pin}", f"`F41 P{part.pin} V1/V0 M0` (on at 1)"
    if isinstance(part, GpioOutput):
        level = "active high" if part.active_high else "active low"
        return f"Pi GPIO BCM {part.pin}", f"gpiozero OutputDevice, {level}"
    raise TypeError(f"not an output: {part!r}")


def _servo(part: object) -> tuple[str, str]:
    if isinstance(part, FirmwareServo):
        return f"FarmBot servo header pin {part.pin}", f"`F61 P{part.pin} V<degrees>`"
    if isinstance(part, GpioServo):
        return f"Pi GPIO BCM {part.pin}", "gpiozero AngularServo, 0-180 degrees"
    raise TypeError(f"not a servo: {part!r}")


def _analog(part: object) -> tuple[str, str]:
    if isinstance(part, FirmwareAnalogInput):
        return (f"FarmBot analog pin {part.pin} (A{part.pin - 54})",
                f"`F42 P{part.pin} M1` (0-1023)")
    if isinstance(part, Mcp3008Input):
        return f"MCP3008 channel {part.channel} on the Pi's SPI", "gpiozero MCP3008"
    raise TypeError(f"not an analog input: {part!r}")


def wiring_rows(config: ToolsConfig) -> list[tuple[str, str, str, str]]:
    """(part, where it is wired, how the code drives it, limits) for every wired part."""
    rotary, shears, nozzle, depth = config.rotary, config.shears, config.nozzle, config.depth
    guard = "at most {1:g} s on (firmware pin guard {0})"
    rows = [
        ("rotary pruner motor (relay)", *_output(rotary.motor),
         guard.format(rotary.motor_pin_guard, rotary.motor_max_on_s)
         if isinstance(rotary.motor, FirmwareOutput)
         else f"at most {rotary.motor_max_on_s:g} s on (GPIO timer)"),
        ("shears tilt servo", *_servo(shears.tilt), "stowed after every sequence"),
        ("shears cut-angle servo", *_servo(shears.angle), "stowed after every sequence"),
        ("shears closing servo (cable, continuous)", *_servo(shears.closer),
         "stopped after every sequence"),
        ("water valve (solenoid)", *_output(nozzle.valve),
         guard.format(nozzle.pin_guard, nozzle.valve_max_open_s)
         if isinstance(nozzle.valve, FirmwareOutput)
         else f"at most {nozzle.valve_max_open_s:g} s open (GPIO timer)"),
        ("depth sensor (Sharp IR, analog)", *_analog(depth.input), "read at the prune point"),
        ("tool verification (UTM)", f"FarmBot board pin {config.tool_verification_pin}",
         f"`F43 P{config.tool_verification_pin} M2` (INPUT_PULLUP), read with `F42 ... M0`",
         "0 = a tool is mounted"),
    ]
    return rows


def wiring_table_md(config: ToolsConfig | None = None) -> str:
    """The wiring as a markdown table (the README's is this of the defaults)."""
    rows = wiring_rows(config or ToolsConfig())
    lines = ["| part | wired to | driven by | limits |", "|---|---|---|---|"]
    lines += [f"| {' | '.join(r)} |" for r in rows]
    return "\n".join(lines)
