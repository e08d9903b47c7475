"""Firmware 6.6.x parameters: ids, names and defaults, as data.

The ids and defaults, and their order, are those the real firmware 6.6.23 prints at boot
(`R21 P<id> V<value> Q0`, see the transcript in tests/farmbot/data). The names follow the
firmware's parameter list; the names of 161-177 are the least certain (the ids and defaults
are exact). Values are integers in the firmware's own units: steps, steps/s, seconds, pins.

Presets are parameter sets a host uploads after each reset (`F22 P<id> V<value>`);
`check_value()` holds a value to the range the firmware accepts for its parameter.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

INT16 = (-32768, 32767)  # the firmware keeps parameters in 16-bit EEPROM cells
_BOOLEAN_STEMS = ("USE_EEPROM", "E_STOP_ON_MOV_ERR", "KEEP_ACTIVE", "HOME_AT_BOOT",
                  "INVERT_ENDPOINTS", "ENABLE_ENDPOINTS", "INVERT_MOTOR", "SECONDARY_MOTOR",
                  "STOP_AT_HOME", "HOME_UP", "INVERT_2_ENDPOINTS", "ENCODER_ENABLED",
                  "ENCODER_TYPE", "USE_FOR_POS", "ENCODER_INVERT", "STOP_AT_MAX",
                  "AXIS_STEALTH", "ACTIVE_STATE", "CONFIG_OK")
_RANGES: tuple[tuple[str, tuple[int, int]], ...] = (
    ("MOV_NR_RETRY", (0, 100)),
    ("TIMEOUT", (1, 3600)),  # s
    ("STEPS_ACC_DEC", (1, 32767)),
    ("STEP_PER_MM", (1, 32767)),
    ("MIN_SPD", (1, 32767)),  # steps/s
    ("HOME_SPEED", (1, 32767)),
    ("MAX_SPD", (1, 32767)),
    ("MOTOR_CURRENT", (0, 2000)),  # mA
    ("STALL_SENSITIVITY", (-63, 63)),  # the TMC2130's StallGuard threshold
    ("MICROSTEPS", (0, 256)),
    ("MISSED_STEPS_MAX", (0, 32767)),
    ("ENCODER_SCALING", (1, 32767)),
    ("MISSED_STEPS_DECAY", (0, 32767)),
    ("AXIS_NR_STEPS", (0, 32767)),
    ("CALIBRATION", (0, 32767)),
    ("PIN_NR", (0, 69)),
    ("TIME_OUT", (0, 32767)),  # s
)


def _range_of(name: str) -> tuple[int, int]:
    for stem in _BOOLEAN_STEMS:
        if stem in name:
            return (0, 1)
    for stem, bounds in _RANGES:
        if stem in name:
            return bounds
    return INT16


@dataclass(frozen=True)
class ParamSpec:
    """One firmware parameter: `id`, upper-case `name` (without prefix) and boot `default`;
    `low`..`high` is the range of values it takes."""

    id: int
    name: str
    default: int

    @property
    def low(self) -> int:
        return _range_of(self.name)[0]

    @property
    def high(self) -> int:
        return _range_of(self.name)[1]


def _xyz(first_id: int, stem: str, defaults: tuple[int, int, int]) -> list[ParamSpec]:
    return [
        ParamSpec(first_id + i, f"{stem}_{axis}", value)
        for i, (axis, value) in enumerate(zip("XYZ", defaults, strict=True))
    ]


SPECS: tuple[ParamSpec, ...] = (
    ParamSpec(0, "PARAM_VERSION", 1),
    ParamSpec(2, "PARAM_CONFIG_OK", 0),
    ParamSpec(3, "PARAM_USE_EEPROM", 0),
    ParamSpec(4, "PARAM_E_STOP_ON_MOV_ERR", 0),
    ParamSpec(5, "PARAM_MOV_NR_RETRY", 3),
    *_xyz(11, "MOVEMENT_TIMEOUT", (120, 120, 120)),
    *_xyz(15, "MOVEMENT_KEEP_ACTIVE", (0, 0, 1)),
    *_xyz(18, "MOVEMENT_HOME_AT_BOOT", (0, 0, 0)),
    *_xyz(21, "MOVEMENT_INVERT_ENDPOINTS", (0, 0, 0)),
    *_xyz(25, "MOVEMENT_ENABLE_ENDPOINTS", (0, 0, 0)),
    *_xyz(31, "MOVEMENT_INVERT_MOTOR", (0, 0, 0)),
    ParamSpec(36, "MOVEMENT_SECONDARY_MOTOR_X", 1),
    ParamSpec(37, "MOVEMENT_SECONDARY_MOTOR_INVERT_X", 1),
    *_xyz(41, "MOVEMENT_STEPS_ACC_DEC", (300, 300, 300)),
    ParamSpec(44, "MOVEMENT_STEPS_ACC_DEC_Z2", 300),
    *_xyz(45, "MOVEMENT_STOP_AT_HOME", (0, 0, 0)),
    *_xyz(51, "MOVEMENT_HOME_UP", (0, 0, 1)),
    *_xyz(55, "MOVEMENT_STEP_PER_MM", (5, 5, 25)),
    *_xyz(61, "MOVEMENT_MIN_SPD", (50, 50, 50)),
    ParamSpec(64, "MOVEMENT_MIN_SPD_Z2", 50),
    *_xyz(65, "MOVEMENT_HOME_SPEED", (50, 50, 50)),
    *_xyz(71, "MOVEMENT_MAX_SPD", (400, 400, 400)),
    ParamSpec(74, "MOVEMENT_MAX_SPD_Z2", 400),
    *_xyz(75, "MOVEMENT_INVERT_2_ENDPOINTS", (0, 0, 0)),
    *_xyz(81, "MOVEMENT_MOTOR_CURRENT", (600, 600, 600)),
    *_xyz(85, "MOVEMENT_STALL_SENSITIVITY", (30, 30, 30)),
    *_xyz(91, "MOVEMENT_MICROSTEPS", (0, 0, 0)),
    *_xyz(101, "ENCODER_ENABLED", (0, 0, 0)),
    *_xyz(105, "ENCODER_TYPE", (0, 0, 0)),
    *_xyz(111, "ENCODER_MISSED_STEPS_MAX", (5, 5, 5)),
    *_xyz(115, "ENCODER_SCALING", (5556, 5556, 5556)),
    *_xyz(121, "ENCODER_MISSED_STEPS_DECAY", (5, 5, 5)),
    *_xyz(125, "ENCODER_USE_FOR_POS", (0, 0, 0)),
    *_xyz(131, "ENCODER_INVERT", (0, 0, 0)),
    *_xyz(141, "MOVEMENT_AXIS_NR_STEPS", (0, 0, 0)),
    *_xyz(145, "MOVEMENT_STOP_AT_MAX", (0, 0, 0)),
    *_xyz(161, "MOVEMENT_CALIBRATION_RETRY", (3, 3, 3)),
    *_xyz(165, "MOVEMENT_AXIS_STEALTH", (0, 0, 0)),
    *_xyz(171, "MOVEMENT_CALIBRATION_DEADZONE", (10, 10, 10)),
    *_xyz(175, "MOVEMENT_CALIBRATION_RETRY_TOTAL", (10, 10, 10)),
    ParamSpec(198, "PIN_REPORT_1_PIN_NR", 0),
    ParamSpec(199, "PIN_REPORT_2_PIN_NR", 0),
    *(
        spec
        for n, base in enumerate((201, 205, 211, 215, 221), start=1)
        for spec in (
            ParamSpec(base, f"PIN_GUARD_{n}_PIN_NR", 0),
            ParamSpec(base + 1, f"PIN_GUARD_{n}_TIME_OUT", 60),
            ParamSpec(base + 2, f"PIN_GUARD_{n}_ACTIVE_STATE", 1),
        )
    ),
)

BY_ID: dict[int, ParamSpec] = {spec.id: spec for spec in SPECS}
BY_NAME: dict[str, ParamSpec] = {spec.name: spec for spec in SPECS}
DEFAULTS: dict[int, int] = {spec.id: spec.default for spec in SPECS}

# Ids the host code refers to by name.
CONFIG_OK = 2
USE_EEPROM = 3
E_STOP_ON_MOV_ERR = 4
MOV_NR_RETRY = 5
TIMEOUT_X = 11
HOME_AT_BOOT_X = 18
INVERT_ENDPOINTS_X = 21
ENABLE_ENDPOINTS_X = 25
STEPS_ACC_DEC_X = 41
STEPS_ACC_DEC_Z2 = 44
STOP_AT_HOME_X = 45
HOME_UP_X = 51
STEP_PER_MM_X = 55
MIN_SPD_X = 61
MIN_SPD_Z2 = 64
HOME_SPEED_X = 65
MAX_SPD_X = 71
MAX_SPD_Z2 = 74
ENCODER_ENABLED_X = 101
ENCODER_MISSED_STEPS_MAX_X = 111
ENCODER_SCALING_X = 115
AXIS_NR_STEPS_X = 141
STOP_AT_MAX_X = 145
PIN_REPORT_1 = 198
PIN_REPORT_2 = 199
PIN_GUARD_BASES: tuple[int, ...] = (201, 205, 211, 215, 221)

AXIS_INDEX: dict[str, int] = {"x": 0, "y": 1, "z": 2}


def axis_param(first_id: int, axis: str) -> int:
    """The id of the per-axis parameter `first_id` (the X id) for `axis` ("x", "y" or "z")."""
    return first_id + AXIS_INDEX[axis]


def param_id(key: int | str) -> int:
    """The id for `key`: an id, or a name such as "MOVEMENT_MAX_SPD_X" (case-insensitive)."""
    if isinstance(key, int):
        if key not in BY_ID:
            raise KeyError(f"unknown firmware parameter id {key}")
        return key
    spec = BY_NAME.get(key.upper())
    if spec is None:
        raise KeyError(f"unknown firmware parameter name {key!r}")
    return spec.id


# Parameters the link itself manages: never set by a preset or an override.
MANAGED: frozenset[int] = frozenset({0, CONFIG_OK})


def check_value(key: int | str, value: int) -> int:
    """The id of `key` when `value` is in its range; ValueError naming the parameter, the
    value and the range otherwise (KeyError for an unknown parameter)."""
    pid = param_id(key)
    spec = BY_ID[pid]
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{spec.name} ({pid}): {value!r} is not a whole number")
    if not spec.low <= value <= spec.high:
        raise ValueError(f"{spec.name} ({pid}): {value} outside {spec.low}..{spec.high}")
    return pid


def merged(overrides: Mapping[int, int]) -> dict[int, int]:
    """The defaults with `overrides` applied (unknown ids raise KeyError)."""
    values = dict(DEFAULTS)
    for key, value in overrides.items():
        values[param_id(key)] = int(value)
    return values


# A Genesis (Farmduino with rotary encoders on all axes): homing and stall detection work
# through the encoders, home speeds high enough to home a 3 m axis within the 120 s timeout,
# and no travel below home.
GENESIS_ENCODERS: dict[int, int] = {
    101: 1, 102: 1, 103: 1,  # ENCODER_ENABLED
    65: 200, 66: 200, 67: 200,  # MOVEMENT_HOME_SPEED, steps/s
    45: 1, 46: 1, 47: 1,  # MOVEMENT_STOP_AT_HOME
}

# An Express (Farmduino Express, TMC2130 drivers, no encoders): homing and stall detection
# through the drivers' stall detection, which the Express build of the firmware switches on
# with the encoder parameters; the drivers' current and stall threshold as FarmBot ships
# them. An inference from FarmBot's setup of the Express, not measured here.
EXPRESS_STALL_DETECTION: dict[int, int] = {
    101: 1, 102: 1, 103: 1,  # ENCODER_ENABLED: stall detection on
    81: 600, 82: 600, 83: 600,  # MOVEMENT_MOTOR_CURRENT, mA
    85: 30, 86: 30, 87: 30,  # MOVEMENT_STALL_SENSITIVITY
    65: 200, 66: 200, 67: 200,  # MOVEMENT_HOME_SPEED, steps/s
    45: 1, 46: 1, 47: 1,  # MOVEMENT_STOP_AT_HOME
}

PRESETS: dict[str, dict[int, int]] = {
    "genesis": GENESIS_ENCODERS,
    "express": EXPRESS_STALL_DETECTION,
    "defaults": {},  # the firmware's own (no encoders: homing cannot find home)
}
DEFAULT_PRESET = "genesis"
