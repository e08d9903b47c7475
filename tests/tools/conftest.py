"""Fixtures for the tool tests: the firmware emulator on a real pty with a started link and
gantry, the emulated rack and depth sensor, and gpiozero's MockFactory with PWM pins."""

from __future__ import annotations

import asyncio
import re
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from gpiozero import Device
from gpiozero.pins.mock import MockFactory, MockPWMPin

from drivers.farmbot import params as P
from drivers.farmbot.emulator import FirmwareEmulator
from drivers.farmbot.gantry import Gantry, GantryLimits
from drivers.farmbot.link import FarmbotLink, LinkConfig
from drivers.farmbot.pins import PinWrite, ServoMove
from drivers.farmbot.pty_server import PtyServer
from drivers.tools.config import ToolsConfig
from drivers.tools.depth import DepthCalibration
from drivers.tools.emulation import RackTwin, attach_depth_sensor
from drivers.tools.toolkit import ToolKit, firmware_parameters, safe_outputs

TIME_SCALE = 100.0  # firmware time runs 100x real time
LIMITS = GantryLimits(x_max_mm=2900, y_max_mm=1400, z_soil_mm=-400)
SLOT = {"z_mm": -60.0, "speed_pct": 100.0, "pull_out_dx_mm": 60.0}


def fast_config(**overrides: Any) -> ToolsConfig:
    """The default ToolsConfig with short timings and a shallow rack, for fast tests."""
    data: dict[str, Any] = {
        "rotary": {
            "spin_up_s": 0.0,
            "cut_speed_pct": 100.0,
            "variants": {
                "rotary_y": {"cut_axis": "y", "slot": {"x_mm": 20, "y_mm": 250, **SLOT},
                             "geometry": {"sensor_above_tip_mm": 80}},
                "rotary_x": {"cut_axis": "x", "slot": {"x_mm": 20, "y_mm": 400, **SLOT},
                             "geometry": {"sensor_above_tip_mm": 80}},
            },
        },
        "shears": {"close_s": 0.02, "reopen_s": 0.02, "settle_s": 0.0},
        "nozzle": {"flow_ml_per_s": 4000.0, "valve_max_open_s": 1.0, "dose_z_mm": -40.0,
                   "slot": {"x_mm": 20, "y_mm": 100, **SLOT}},
        "depth": {"samples": 1},
    }
    for key, value in overrides.items():
        data[key] = {**data.get(key, {}), **value} if isinstance(value, dict) else value
    return ToolsConfig.model_validate(data)


def untagged(lines: list[str]) -> list[str]:
    """Command lines without their ` Q<n>` tag."""
    return [re.sub(r" Q\d+$", "", line) for line in lines]


@dataclass
class Rig:
    """The emulator on a pty, a started link, the gantry, and what the pins did."""

    emulator: FirmwareEmulator
    server: PtyServer
    link: FarmbotLink
    gantry: Gantry
    writes: list[PinWrite] = field(default_factory=list)
    servos: list[ServoMove] = field(default_factory=list)
    canopy_cm: float = 20.0
    twin: RackTwin | None = None
    toolkits: list[ToolKit] = field(default_factory=list)

    def mark(self) -> int:
        """A position in the received commands, for sent_since()."""
        return len(self.emulator.received)

    def sent_since(self, mark: int) -> list[str]:
        """Command lines the firmware read since `mark`, without tags."""
        return untagged(self.emulator.received[mark:])

    def pin_values(self, pin: int) -> list[tuple[int, str]]:
        """(value, cause) of every write to `pin`, in order."""
        return [(w.value, w.cause) for w in self.writes if w.pin == pin]

    def servo_angles(self, pin: int) -> list[int | None]:
        """Every angle set on servo `pin`, in order (None: detached)."""
        return [s.angle_deg for s in self.servos if s.pin == pin]

    async def toolkit(self, config: ToolsConfig | None = None, *,
                      pin_factory: Any = None, mounted: str | None = None,
                      time_scale: float = 1.0) -> ToolKit:
        """A prepared ToolKit with the rack twin and the depth sensor wired; `time_scale`
        TIME_SCALE makes its waits machine seconds like the emulator's."""
        config = config or fast_config()
        if self.twin is None:
            self.twin = RackTwin(self.emulator, config.slots(), on_utm=mounted)
        tools = ToolKit(self.gantry, config, pin_factory=pin_factory, time_scale=time_scale)
        self.toolkits.append(tools)
        calibration = DepthCalibration.fit(list(config.depth.calibration))
        if config.depth.input.kind == "firmware":
            attach_depth_sensor(self.emulator, config.depth.input.pin, calibration,
                                lambda _position: self.canopy_cm)
        await tools.prepare(mounted)
        return tools


@pytest.fixture
async def rig(tmp_path: Path) -> AsyncIterator[Rig]:
    """Emulator at TIME_SCALE on a pty, link READY (homed), gantry with LIMITS."""
    emulator = FirmwareEmulator(time_scale=TIME_SCALE)
    server = PtyServer(emulator, link_path=tmp_path / "ttyFARMBOT")
    await server.start()
    parameters = {**P.GENESIS_ENCODERS, **firmware_parameters(fast_config())}
    safe_pins, safe_servos = safe_outputs(fast_config())
    link = FarmbotLink(LinkConfig(
        f"serial://{server.path}", parameters=parameters, home_at_start=("z", "y", "x"),
        safe_pins=safe_pins, safe_servos=safe_servos,
        time_scale=TIME_SCALE, first_line_timeout_s=0.3, command_timeout_s=0.5,
        move_margin_s=1.0, reconnect_min_s=0.05, reconnect_max_s=0.2,
    ))
    await link.start(timeout_s=10.0)
    made = Rig(emulator, server, link, Gantry(link, LIMITS))
    emulator.pins.on_write(None, made.writes.append)
    emulator.pins.on_servo(None, made.servos.append)
    yield made
    for tools in made.toolkits:
        await tools.shutdown()
    if made.twin is not None:
        made.twin.close()
    await link.close()
    await server.stop()


@pytest.fixture
def mock_factory() -> Iterator[MockFactory]:
    """gpiozero's MockFactory with PWM pins; reset (devices closed) afterwards."""
    factory = MockFactory(pin_class=MockPWMPin)
    previous = Device.pin_factory
    Device.pin_factory = factory
    yield factory
    factory.reset()
    Device.pin_factory = previous


async def wait_until(predicate: Callable[[], bool], timeout_s: float = 10.0) -> None:
    """Wait until predicate() is true (polling; a TimeoutError after timeout_s)."""

    async def poll() -> None:
        while not predicate():
            await asyncio.sleep(0.002)

    await asyncio.wait_for(poll(), timeout_s)
