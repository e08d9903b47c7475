"""The parts on their own: depth conversion, GPIO outputs on gpiozero's MockFactory, the
valve's limit timer, and firmware parts over the emulator."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

import pytest
from gpiozero import Device
from gpiozero.pins.mock import MockFactory, MockSPIDevice

from drivers.tools.config import (
    DepthConfig,
    GpioOutput,
    GpioServo,
    Mcp3008Input,
    NozzleConfig,
    RotaryConfig,
    ShearsConfig,
)
from drivers.tools.depth import DepthCalibration, DepthSensor
from drivers.tools.errors import DepthOutOfRange, DeviceClosed, ToolConfigError
from drivers.tools.outputs import (
    build_analog_input,
    build_angle_servo,
    build_speed_servo,
    build_switch,
    make_pin_factory,
)
from drivers.tools.parts import Nozzle, RotaryPruner, Shears

from .conftest import Rig, fast_config, untagged

PAIRS = [(688, 10.0), (368, 20.0), (285, 30.0), (240, 40.0), (199, 50.0)]


def _states(factory: MockFactory, pin: int) -> list[float]:
    return [round(float(s.state), 4) for s in factory.pin(pin).states]


def test_depth_calibration_fits_the_reference_pairs() -> None:
    curve = DepthCalibration.fit(PAIRS)
    for raw, cm in PAIRS:
        assert curve.raw_to_cm(raw) == pytest.approx(cm, abs=2.5)
    assert curve.max_error_cm < 2.5
    readings = [curve.raw_to_cm(raw) for raw in range(150, 1024, 25)]
    assert readings == sorted(readings, reverse=True)  # farther reads lower
    assert curve.raw_to_cm(curve.cm_to_raw(27.0)) == pytest.approx(27.0)
    assert curve.raw_to_cm(10) == float("inf")  # below the curve's pole: no distance


def test_bad_calibrations_are_refused_with_the_pair_named() -> None:
    with pytest.raises(ToolConfigError, match="do not fall"):
        DepthCalibration.fit([(200, 10.0), (600, 40.0)])
    with pytest.raises(ToolConfigError, match=r"\(300, 60.0\) is .* cm off"):
        DepthCalibration.fit([*PAIRS, (300, 60.0)], max_error_cm=5.0)


async def test_depth_sensor_valid_range_and_clear_errors(mock_factory: MockFactory) -> None:
    sensor = DepthSensor(_FixedInput([368, 360, 900]), DepthConfig(samples=3))
    reading = await sensor.measure()
    assert reading.raw == 368 and reading.samples == (368, 360, 900)
    assert reading.cm == pytest.approx(20.0, abs=1.5)
    assert sensor.convert(240) == pytest.approx(37.8, abs=0.1)
    with pytest.raises(DepthOutOfRange, match=r"read 199, i.e. 50.8 cm, outside the valid "
                                              r"range 10-40 cm") as info:
        sensor.convert(199)
    assert info.value.raw == 199 and info.value.cm == pytest.approx(50.8, abs=0.1)
    with pytest.raises(DepthOutOfRange, match="read 1000"):
        sensor.convert(1000)
    with pytest.raises(DepthOutOfRange, match="no distance") as info:
        sensor.convert(20)
    assert info.value.cm is None


class _FixedInput:
    """An AnalogInput stand-in for a unit test of the conversion: raw readings in turn."""

    where = "test input"

    def __init__(self, raws: list[int]) -> None:
        self.raws = list(raws)

    async def read_raw(self) -> int:
        return self.raws.pop(0)


class _Mcp3008Chip(MockSPIDevice):
    """The MCP3008's side of the SPI exchange, answering `raw` on every channel."""

    def __init__(self, raw: int, **pins: object) -> None:
        super().__init__(**pins)  # type: ignore[arg-type]
        self.raw = raw
        self.channels: list[int] = []

    def on_start(self) -> None:
        super().on_start()

    def on_bit(self) -> None:
        bits = self.rx_buf
        if 1 in bits and len(bits) - bits.index(1) == 5:  # start, single-ended, channel bits
            self.channels.append(self.rx_word() & 0b111)
            self.tx_word(0, 2)  # a don't-care bit and the null bit, then the 10-bit result
            self.tx_word(self.raw, 10)


async def test_mcp3008_channel_reads_through_gpiozero() -> None:
    factory = MockFactory()  # plain mock pins: the SPI clock pin is not a PWM pin
    previous, Device.pin_factory = Device.pin_factory, factory  # software SPI uses the global
    chip = _Mcp3008Chip(368, clock_pin=11, mosi_pin=10, miso_pin=9, select_pin=8,
                        pin_factory=factory)
    config = Mcp3008Input(channel=3, clock_pin=11, mosi_pin=10, miso_pin=9, select_pin=8)
    analog = build_analog_input("depth", config, gantry=None, pin_factory=factory)
    try:
        sensor = DepthSensor(analog, DepthConfig(input=config, samples=1))
        reading = await sensor.measure()
        assert reading.raw == 368
        assert reading.cm == pytest.approx(20.0, abs=1.5)
        assert chip.channels and set(chip.channels) == {3}
    finally:
        analog.close()
        chip.close()
        factory.reset()
        Device.pin_factory = previous


async def test_gpio_switch_history_close_twice_and_use_after_close(
    mock_factory: MockFactory,
) -> None:
    relay = build_switch("motor", GpioOutput(pin=17), gantry=None, pin_factory=mock_factory)
    low = build_switch("valve", GpioOutput(pin=27, active_high=False), gantry=None,
                       pin_factory=mock_factory)
    await relay.prepare()
    await relay.set(True)
    await relay.set(False)
    await low.set(True)
    assert _states(mock_factory, 17) == [0.0, 1.0, 0.0]
    # active low: off (high) at construction, on drives the pin low
    assert _states(mock_factory, 27) == [0.0, 1.0, 0.0]
    low.close()
    # closing drives it off (high), then gpiozero releases the pin as an input
    assert _states(mock_factory, 27)[-2:] == [1.0, 0.0]
    assert mock_factory.pin(27).function == "input"
    low.close()
    with pytest.raises(DeviceClosed, match="valve"):
        await low.set(True)
    relay.close()


async def test_gpio_shears_servo_pulses_in_order(mock_factory: MockFactory) -> None:
    config = ShearsConfig(tilt=GpioServo(pin=12), angle=GpioServo(pin=13),
                          closer=GpioServo(pin=18), close_s=0.01, reopen_s=0.01, settle_s=0.0)
    shears = Shears(
        build_angle_servo("tilt", config.tilt, gantry=None, pin_factory=mock_factory),
        build_angle_servo("angle", config.angle, gantry=None, pin_factory=mock_factory),
        build_speed_servo("closer", config.closer, gantry=None, pin_factory=mock_factory),
        config,
    )
    assert not shears.stowed  # unknown until stowed
    await shears.stow()
    assert shears.stowed
    assert await shears.orient(45.0) == 45.0
    await shears.tilt_to_cut()
    assert not shears.stowed
    assert await shears.close_and_reopen() == (0.01, 0.01)
    await shears.stow()
    # 50 Hz, 1.0-2.0 ms: duty 0.05 at 0 deg, 0.075 at 90, 0.1 at 180
    assert _states(mock_factory, 12) == [0.0, 0.05, 0.075, 0.05]  # stowed, vertical, stowed
    assert _states(mock_factory, 13) == [0.0, 0.075, 0.0625, 0.075]  # 90, 45, 90
    assert _states(mock_factory, 18) == [0.0, 0.1, 0.05, 0.0]  # wind, unwind, no pulses
    for servo in (shears.tilt, shears.angle, shears.closer):
        servo.close()


async def test_gpio_valve_is_closed_by_its_timer_when_nobody_closes_it(
    mock_factory: MockFactory,
) -> None:
    valve = build_switch("valve", GpioOutput(pin=22), gantry=None, pin_factory=mock_factory)
    nozzle = Nozzle(valve, NozzleConfig(valve=GpioOutput(pin=22), valve_max_open_s=1.0,
                                        flow_ml_per_s=100.0, dose_ml=50.0, slot=None))
    await nozzle.open()  # the controller "hangs" from here: no close
    for _ in range(500):
        if not mock_factory.pin(22).state:
            break
        await asyncio.sleep(0.01)
    assert _states(mock_factory, 22) == [0.0, 1.0, 0.0]
    assert nozzle.guard_trips == 1 and not nozzle.is_open
    given = await nozzle.dose(20.0)
    assert given.open_s == pytest.approx(0.2)
    assert _states(mock_factory, 22)[-2:] == [1.0, 0.0]
    assert nozzle.guard_trips == 1  # a dose closes the valve itself
    with pytest.raises(ToolConfigError, match="more than valve_max_open_s"):
        await nozzle.dose(500.0)
    valve.close()


async def test_gpio_motor_is_turned_off_by_its_timer_when_nobody_does(
    mock_factory: MockFactory,
) -> None:
    motor = build_switch("motor", GpioOutput(pin=17), gantry=None, pin_factory=mock_factory)
    rotary = RotaryPruner(motor, RotaryConfig(motor=GpioOutput(pin=17), motor_max_on_s=1.0))
    await rotary.spin(True)  # the controller "hangs" from here
    for _ in range(500):
        if not mock_factory.pin(17).state:
            break
        await asyncio.sleep(0.01)
    assert _states(mock_factory, 17) == [0.0, 1.0, 0.0]
    assert rotary.limit is not None and rotary.limit.trips == 1
    await rotary.spin(True)
    await rotary.spin(False)  # off in time: the timer is disarmed
    await asyncio.sleep(1.2)
    assert rotary.limit.trips == 1
    motor.close()


async def test_firmware_motor_is_turned_off_by_the_pin_guard(rig: Rig) -> None:
    tools = await rig.toolkit(fast_config(rotary={"motor_max_on_s": 2.0}), mounted=None)
    assert rig.link.parameters[205] == 48  # the motor's guard, uploaded with the link's
    await tools.rotary.spin(True)  # and then this host dies
    await asyncio.wait_for(_until(lambda: rig.pin_values(48)[-1] == (0, "pin_guard")), 10)
    on = next(w for w in reversed(rig.writes) if w.pin == 48 and w.value == 1)
    off = next(w for w in reversed(rig.writes) if w.pin == 48 and w.cause == "pin_guard")
    assert off.firmware_time_s - on.firmware_time_s >= 2.0


async def _until(predicate: Callable[[], bool]) -> None:
    while not predicate():
        await asyncio.sleep(0.005)


def test_pin_factory_by_name_or_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    assert type(make_pin_factory("mock")).__name__ == "MockFactory"
    monkeypatch.setenv("GPIOZERO_PIN_FACTORY", "mock")
    assert type(make_pin_factory(None)).__name__ == "MockFactory"
    monkeypatch.delenv("GPIOZERO_PIN_FACTORY")
    assert make_pin_factory(None) is None  # gpiozero picks its default on first use
    with pytest.raises(ToolConfigError, match="unknown gpiozero pin factory 'bogus'"):
        make_pin_factory("bogus")


async def test_firmware_parts_send_f41_f61_f42(rig: Rig) -> None:
    from drivers.tools.config import FirmwareAnalogInput, FirmwareOutput, FirmwareServo

    mark = rig.mark()
    relay = build_switch("motor", FirmwareOutput(pin=48), gantry=rig.gantry, pin_factory=None)
    closer = build_speed_servo("closer", FirmwareServo(pin=5), gantry=rig.gantry,
                               pin_factory=None)
    tilt = build_angle_servo("tilt", FirmwareServo(pin=6), gantry=rig.gantry, pin_factory=None)
    analog = build_analog_input("depth", FirmwareAnalogInput(pin=55), gantry=rig.gantry,
                                pin_factory=None)
    rig.emulator.pins.set_input_volts(55, 1.8)
    await relay.prepare()
    await relay.set(True)
    await closer.set_speed(-0.5)
    await closer.stop()
    await tilt.set_angle(89.6)
    assert await analog.read_raw() == round(1.8 / 5 * 1023)
    assert rig.sent_since(mark) == [
        "F43 P48 M1", "F41 P48 V0 M0", "F41 P48 V1 M0", "F61 P5 V45", "F61 P5 V90",
        "F61 P6 V90", "F42 P55 M1",
    ]
    assert rig.pin_values(48) == [(0, "command"), (1, "command")]
    assert rig.servo_angles(5) == [45, 90]
    assert untagged(["F61 P6 V90 Q7"]) == ["F61 P6 V90"]


async def test_a_lost_link_mid_cut_leaves_the_motor_off_once_it_is_back(rig: Rig) -> None:
    from drivers.farmbot.link import LinkState

    tools = await rig.toolkit(mounted=None)
    await tools.rotary.spin(True)
    rig.server.unplug()  # the USB cable, mid-cut: the board keeps the motor running
    await asyncio.wait_for(_until(lambda: rig.link.state is LinkState.CONNECTING), 10)
    mark = rig.mark()
    await rig.server.replug()
    await rig.link.wait_ready(timeout_s=10)
    sent = rig.sent_since(mark)
    motion = next(n for n, line in enumerate(sent) if line.startswith(("G00", "F1")))
    assert sent.index("F41 P48 V0 M0") < motion  # off before the link homes again
    assert rig.pin_values(48)[-1] == (0, "command")
    assert not tools.rotary.running
