"""Configuration models and the geometry of a cut: angles, variants, transform, height, path."""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from drivers.tools.config import ToolsConfig
from drivers.tools.errors import ToolConfigError
from drivers.tools.geometry import (
    BedTransform,
    cut_height,
    orthogonality_deg,
    rotary_cut_axis,
    servo_angle_for_cut,
    shears_cut_angle_deg,
)
from drivers.tools.toolkit import firmware_parameters, safe_outputs, short_path


def test_defaults_are_the_papers_garden_and_round_trip() -> None:
    config = ToolsConfig()
    assert (config.rotary.motor.kind, config.rotary.motor.pin) == ("firmware", 48)
    assert (config.nozzle.valve.kind, config.nozzle.valve.pin) == ("firmware", 8)
    assert config.nozzle.dose_ml == 200.0
    assert config.nozzle.dose_ml / config.nozzle.flow_ml_per_s == pytest.approx(3.5)
    assert [config.shears.closer.pin, config.shears.angle.pin, config.shears.tilt.pin] == [5, 11, 6]
    assert config.depth.calibration[0] == (688, 10.0)
    assert sorted(config.slots()) == ["nozzle", "rotary_x", "rotary_y"]
    assert ToolsConfig.model_validate_json(config.model_dump_json()) == config
    gpio = ToolsConfig.model_validate({"nozzle": {"valve": {"kind": "gpio", "pin": 17}}})
    assert gpio.nozzle.valve.kind == "gpio"


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"nozzle": {"valve": {"kind": "gpio", "pin": 17, "colour": "red"}}}, "colour"),
        ({"shears": {"tilt": {"kind": "firmware", "pin": 7}}}, "no servo header"),
        ({"nozzle": {"valve": {"kind": "relay", "pin": 8}}}, "kind"),
        ({"nozzle": {"valve": {"kind": "gpio", "pin": 40}}}, "pin"),
        ({"rotary": {"motor": {"kind": "firmware", "pin": 8}}}, "already used by rotary.motor"),
        ({"nozzle": {"valve_max_open_s": 2.0}}, "longer than valve_max_open_s"),
        ({"depth": {"min_cm": 40, "max_cm": 10}}, "min_cm"),
        ({"depth": {"calibration": [[688, 10.0], [2000, 20.0]]}}, "outside 0-1023"),
        ({"shears": {"close_speed": 0}}, "close_speed"),
        ({"rotary": {"variants": {}}}, "one rotary variant per cut axis"),
        ({"cut_overshoot_cm": -1}, "cut_overshoot_cm"),
    ],
)
def test_bad_configuration_names_what_is_wrong(data: dict, message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        ToolsConfig.model_validate(data)


def test_pin_guards_for_the_valve_and_the_motor_on_firmware_pins() -> None:
    # the guard counts whole seconds (it turns off between T - 1 and T s): T = ceil(max) + 1
    assert firmware_parameters(ToolsConfig()) == {201: 8, 202: 11, 203: 1,
                                                  205: 48, 206: 61, 207: 1}
    rounded = ToolsConfig.model_validate(
        {"nozzle": {"valve_max_open_s": 7.9, "pin_guard": 3,
                    "valve": {"kind": "firmware", "pin": 9}},
         "rotary": {"motor_max_on_s": 20.5, "motor_pin_guard": 5}})
    assert firmware_parameters(rounded) == {211: 9, 212: 9, 213: 1,  # no dose cut short
                                            221: 48, 222: 22, 223: 1}
    gpio = ToolsConfig.model_validate({"nozzle": {"valve": {"kind": "gpio", "pin": 17}},
                                       "rotary": {"motor": {"kind": "gpio", "pin": 27}}})
    assert firmware_parameters(gpio) == {}


def test_the_valve_and_the_motor_need_their_own_pin_guard() -> None:
    with pytest.raises(ValidationError, match="each output needs its own pin guard"):
        ToolsConfig.model_validate({"rotary": {"motor_pin_guard": 1}})


def test_safe_outputs_are_every_firmware_output_in_its_safe_state() -> None:
    pins, servos = safe_outputs(ToolsConfig())
    assert pins == {48: 0, 8: 0}  # motor off, valve closed
    assert servos == {5: 90, 6: 0, 11: 90}  # closer stopped, shears stowed
    gpio_tilt = ToolsConfig.model_validate({"shears": {"tilt": {"kind": "gpio", "pin": 12}}})
    assert 6 not in safe_outputs(gpio_tilt)[1]  # only the firmware's servos


def test_an_active_low_firmware_output_is_refused() -> None:
    """The firmware writes 0 to its pins at an e-stop and after a reset: an active-low
    motor or valve would switch on exactly when everything must stop."""
    with pytest.raises(ValidationError, match="must switch on at 1"):
        ToolsConfig.model_validate(
            {"rotary": {"motor": {"kind": "firmware", "pin": 48, "active_high": False}}})
    with pytest.raises(ValidationError, match="must switch on at 1"):
        ToolsConfig.model_validate(
            {"nozzle": {"valve": {"kind": "firmware", "pin": 8, "active_high": False}}})


@pytest.mark.parametrize(
    ("vector", "angle_deg", "axis"),
    [
        ((1.0, 0.0), 90.0, "y"),  # growing along +x: blades along y
        ((-1.0, 0.0), 90.0, "y"),
        ((0.0, 1.0), 0.0, "x"),
        ((0.0, -2.0), 0.0, "x"),
        ((1.0, 1.0), 135.0, "x"),  # a tie picks the x-cutter
        ((-1.0, 1.0), 45.0, "x"),
        ((3.0, 1.0), 90.0 + math.degrees(math.atan2(1, 3)), "y"),
        ((1.0, -3.0), (90.0 + math.degrees(math.atan2(-3, 1))) % 180, "x"),
    ],
)
def test_angles_chosen_for_centre_to_point_vectors(
    vector: tuple[float, float], angle_deg: float, axis: str
) -> None:
    center = (50.0, 60.0)
    point = (center[0] + vector[0], center[1] + vector[1])
    angle = shears_cut_angle_deg(center, point)
    assert angle == pytest.approx(angle_deg)
    assert 0 <= angle < 180
    blade = (math.cos(math.radians(angle)), math.sin(math.radians(angle)))
    assert blade[0] * vector[0] + blade[1] * vector[1] == pytest.approx(0.0, abs=1e-9)
    assert rotary_cut_axis(center, point) == axis
    other = "y" if axis == "x" else "x"
    assert orthogonality_deg(axis, center, point) >= orthogonality_deg(other, center, point)


def test_centre_equal_to_point_and_bad_points_are_refused() -> None:
    with pytest.raises(ValueError, match="plant centre"):
        shears_cut_angle_deg((10, 10), (10, 10))
    with pytest.raises(ValueError, match="two numbers"):
        rotary_cut_axis((10, 10), (10,))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="finite"):
        rotary_cut_axis((10, 10), (math.nan, 1))


def test_bed_to_gantry_transform_offsets_the_right_half_along_x() -> None:
    config = ToolsConfig()
    left = BedTransform.of("left", config.halves["left"])
    right = BedTransform.of("right", config.halves["right"])
    assert left.to_gantry_mm((0, 0)) == (150.0, 0.0)
    assert left.to_gantry_mm((12.5, 40)) == (275.0, 400.0)
    assert right.to_gantry_mm((12.5, 40)) == (1775.0, 400.0)
    assert right.to_bed_cm((1775.0, 400.0)) == pytest.approx((12.5, 40.0))
    with pytest.raises(ValueError, match="outside bed half 'left'"):
        left.to_gantry_mm((151, 10))


def test_cut_height_is_d_plus_overshoot_below_the_sensor_clamped_at_the_soil() -> None:
    height = cut_height(0.0, 20.0, sensor_above_tip_mm=80.0, overshoot_cm=5.0, z_soil_mm=-400)
    assert height.z_mm == pytest.approx(-170.0)  # tip to 25 cm below the sensor, 8 cm lower
    assert not height.clamped_at_soil
    deep = cut_height(-100.0, 40.0, sensor_above_tip_mm=0.0, overshoot_cm=5.0, z_soil_mm=-400)
    assert (deep.z_mm, deep.clamped_at_soil, deep.wanted_z_mm) == (-400.0, True, -550.0)
    shallow = cut_height(0.0, 1.0, sensor_above_tip_mm=200.0, overshoot_cm=5.0, z_soil_mm=-400)
    assert shallow.z_mm == 0.0  # never above the measuring height


def test_servo_angle_mapping_and_its_range() -> None:
    assert servo_angle_for_cut(45.0, 0.0, 1.0) == 45.0
    assert servo_angle_for_cut(45.0, 180.0, -1.0) == 135.0
    with pytest.raises(ToolConfigError, match="outside 0-180"):
        servo_angle_for_cut(170.0, 20.0, 1.0)


def test_short_path_visits_every_point_in_a_short_order() -> None:
    points = [(900.0, 0.0), (100.0, 0.0), (500.0, 0.0), (300.0, 0.0), (700.0, 0.0)]
    order = short_path((0.0, 0.0), points)
    assert [points[i][0] for i in order] == [100.0, 300.0, 500.0, 700.0, 900.0]
    grid = [(float(x), float(y)) for x in range(0, 1500, 300) for y in range(0, 1500, 300)]
    order = short_path((0.0, 0.0), grid)
    assert sorted(order) == list(range(len(grid)))
    path = [(0.0, 0.0)] + [grid[i] for i in order]
    length = sum(math.dist(path[k], path[k + 1]) for k in range(len(grid)))
    assert length == pytest.approx(24 * 300.0)  # a serpentine: every step to a neighbour
    assert short_path((0.0, 0.0), []) == []
