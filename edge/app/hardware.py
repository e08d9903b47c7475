"""The hardware the service drives, built from configuration: a FarmBot (a board on a serial
port, or the firmware emulator on a pty), its gantry, and the tools (`drivers.tools.ToolKit`,
GPIO parts through gpiozero's `lgpio` or `mock` pin factory).

`Hardware` is what `GardenApp` talks to (the `Machinery` protocol): `prune()`, `irrigate()`,
`emergency_stop()` (the firmware's `E` at once, GPIO outputs safe), `unlock()`, `position_mm()`
and `close()` (blades off, water off, tools stowed, link closed). edge never imports a
hardware library: everything here goes through drivers' interfaces.
"""

from __future__ import annotations

import contextlib
import logging
import tempfile
from collections.abc import Awaitable, Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from drivers.farmbot.emulator import EmulatorOptions, FirmwareEmulator, Geometry
from drivers.farmbot.gantry import Gantry, GantryLimits
from drivers.farmbot.link import LINK_ESTOP_CAUSES, FarmbotLink, LinkConfig, LinkState
from drivers.farmbot.pty_server import PtyServer
from drivers.tools.config import ToolsConfig
from drivers.tools.depth import DepthCalibration
from drivers.tools.emulation import RackTwin, attach_depth_sensor
from drivers.tools.records import IrrigationRecord, PartRecord, PruneRecord
from drivers.tools.toolkit import ToolKit, firmware_parameters, safe_outputs
from edge.app.config import AppConfig

if TYPE_CHECKING:  # the twin is imported only when a configuration names it
    from drivers.sim.hookup import WorldHookup
    from drivers.sim.world import GardenWorld

log = logging.getLogger(__name__)


class Machinery(Protocol):
    """What the application asks of the machine (gantry + tools)."""

    async def prune(self, plant_center_cm: Sequence[float], point_cm: Sequence[float],
                    tool: str, *, half: str) -> PruneRecord:
        """One cut (see ToolKit.prune); SequenceFailed with the record when a step fails."""
        ...

    async def irrigate(self, plants: Mapping[str, Sequence[float]], dose_ml: float, *,
                       half: str) -> IrrigationRecord:
        """Water `plants` (id -> centre cm) with `dose_ml` each."""
        ...

    def emergency_stop(self) -> None:
        """E-stop now (synchronous, never waits)."""
        ...

    async def unlock(self) -> None:
        """Clear the e-stop; re-home if the position was lost."""
        ...

    def abort_motion(self) -> None:
        """Abort the move in progress (the sequence then fails and makes itself safe)."""
        ...

    async def travel_over(self, point_cm: Sequence[float], *, half: str) -> None:
        """Put the gantry head over `point_cm` of bed half `half` at the safe height."""
        ...

    def head_cm(self, half: str) -> tuple[float, float] | None:
        """Where the gantry head is, cm in bed half `half` (None: unknown)."""
        ...

    def position_mm(self) -> tuple[float, float, float] | None:
        """The gantry's last known position (x, y, z) mm."""
        ...

    def tool_on_mount(self) -> str | None:
        """The tool on the UTM: its name, None for none, "?" when which one is unknown."""
        ...

    async def name_tool(self, name: str | None) -> str | None:
        """The operator says which tool is on the UTM (None: none); checked with the
        verification pin (ToolMountError when it says otherwise)."""
        ...

    def on_link_state(self, listener: Callable[[str], None]) -> None:
        """Call `listener(state name)` when the link changes state."""
        ...

    def on_tool_change(self, hook: Callable[[str, str | None], Awaitable[None]]) -> None:
        """Await `hook(event, tool)` at every mount event (see ToolRack.on_change)."""
        ...

    async def return_tool(self) -> PartRecord:
        """Put the tool on the UTM back in its slot (see ToolKit.return_tool)."""
        ...

    async def close(self) -> None:
        """Everything safe, then released (idempotent)."""
        ...


def tools_config(config: AppConfig) -> ToolsConfig:
    """The tools' configuration with the pin factory the hardware section names."""
    return config.tools.model_copy(update={"gpio_factory": config.hardware.gpio})


class Hardware:
    """The FarmBot and the tools of `config` (call `await start()` first)."""

    def __init__(self, config: AppConfig, *, link_overrides: Mapping[str, Any] | None = None,
                 pin_factory: Any = None, world: GardenWorld | None = None,
                 emulated_depth_cm: Callable[[tuple[float, float, float]], float] | None = None
                 ) -> None:
        self.config = config
        # without a world, what the emulated depth sensor sees at a position, cm (default:
        # hardware.canopy_cm everywhere)
        self.emulated_depth_cm = emulated_depth_cm
        self.tools_config = tools_config(config)
        self.link_overrides = dict(link_overrides or {})
        self.pin_factory = pin_factory
        self.world = world
        self.hookup: WorldHookup | None = None
        self.emulator: FirmwareEmulator | None = None
        self.server: PtyServer | None = None
        self.rack_twin: RackTwin | None = None
        self.link: FarmbotLink | None = None
        self.gantry: Gantry | None = None
        self.tools: ToolKit | None = None
        self._unwire: list[Callable[[], None]] = []
        self._link_dir: tempfile.TemporaryDirectory[str] | None = None
        self._closed = False

    @property
    def emulated(self) -> bool:
        """Whether the FarmBot is the firmware emulator."""
        return self.config.hardware.farmbot == "emulator"

    async def start(self, link_path: Path | None = None) -> None:
        """Open the link (the emulator first when configured), home, prepare the tools.

        The emulator's pty gets a stable path (`link_path`, default a private temporary
        folder's `ttyFARMBOT`), as a board has its /dev/serial/by-id link: a replug makes a
        new pty behind the same path."""
        hw = self.config.hardware
        port = hw.farmbot
        if self.emulated:
            if link_path is None:
                self._link_dir = tempfile.TemporaryDirectory(prefix="polyprune-farmbot-")
                link_path = Path(self._link_dir.name) / "ttyFARMBOT"
            # the emulated machine is as long as the configured gantry travel
            geometry = Geometry.for_limits(hw.x_max_mm, hw.y_max_mm, hw.z_soil_mm)
            self.emulator = EmulatorOptions(time_scale=hw.time_scale, geometry=geometry).build()
            self.server = PtyServer(self.emulator, link_path=link_path)
            await self.server.start()
            port = f"serial://{self.server.path}"
            self.rack_twin = RackTwin(self.emulator, self.tools_config.slots(),
                                      verification_pin=self.tools_config.tool_verification_pin)
        parameters = {**hw.firmware.values(), **firmware_parameters(self.tools_config)}
        safe_pins, safe_servos = safe_outputs(self.tools_config)
        options: dict[str, Any] = {
            "parameters": parameters,
            "safe_pins": safe_pins,
            "safe_servos": safe_servos,
            "home_at_start": ("z", "y", "x") if hw.home_at_start else (),
            "time_scale": hw.time_scale if self.emulated else 1.0,
            "homing_timeout_s": hw.homing_timeout_s,
            **self.link_overrides,
        }
        self.link = FarmbotLink(LinkConfig(port, **options))
        await self.link.start()
        self.gantry = Gantry(self.link, GantryLimits(
            x_max_mm=hw.x_max_mm, y_max_mm=hw.y_max_mm, z_soil_mm=hw.z_soil_mm,
            z_safe_mm=hw.z_safe_mm))
        self.tools = ToolKit(self.gantry, self.tools_config, pin_factory=self.pin_factory,
                             time_scale=hw.time_scale if self.emulated else 1.0)
        if self.emulator is not None and self.world is not None:
            from drivers.sim.hookup import WorldHookup

            self.hookup = WorldHookup(self.world, self.emulator, self.tools_config,
                                      half=self.config.garden.half, z_soil_mm=hw.z_soil_mm,
                                      rack=self.rack_twin, pin_factory=self.tools.pin_factory)
            self._unwire.append(self.hookup.close)
        elif self.emulator is not None and self.tools_config.depth.input.kind == "firmware":
            calibration = DepthCalibration.fit(list(self.tools_config.depth.calibration))
            self._unwire.append(attach_depth_sensor(
                self.emulator, self.tools_config.depth.input.pin, calibration,
                self.emulated_depth_cm or (lambda _position: hw.canopy_cm)))
        await self.tools.prepare()
        log.info("hardware up: %s, gpio %s", "emulator" if self.emulated else port, hw.gpio)

    def _need(self) -> ToolKit:
        if self.tools is None:
            raise RuntimeError("the hardware is not started")
        return self.tools

    async def ready(self) -> ToolKit:
        """The tools, once the link is ready and the position known: waits (at most
        `hardware.link_wait_s`) through a USB blip or a board reset, whose re-homing the
        link does itself, and homes when that homing failed. LinkLost naming the link's
        state when it is not ready in time; while e-stopped it returns at once (the
        sequences then refuse)."""
        tools = self._need()
        assert self.link is not None and self.gantry is not None
        await self.link.wait_ready(self.config.hardware.link_wait_s)
        if self.link.estop_cause in LINK_ESTOP_CAUSES:
            # the link stopped the firmware itself (a lost reply it gave up on, a move's
            # echo that differed): the sequence that met it made itself safe; go on
            log.warning("the link e-stopped the firmware itself (%s): unlocking",
                        self.link.estop_cause)
            await self.gantry.unlock()
        if (not self.link.estop_latched and not self.gantry.position_known
                and self.config.hardware.home_at_start):
            log.warning("the position is not known after the link came back: homing")
            await self.gantry.home("zyx")
        return tools

    async def prune(self, plant_center_cm: Sequence[float], point_cm: Sequence[float],
                    tool: str, *, half: str) -> PruneRecord:
        """One cut with ToolKit.prune, once the link is ready."""
        tools = await self.ready()
        return await tools.prune(plant_center_cm, point_cm, tool, half=half)

    async def irrigate(self, plants: Mapping[str, Sequence[float]], dose_ml: float, *,
                       half: str) -> IrrigationRecord:
        """Water with ToolKit.irrigate, once the link is ready."""
        tools = await self.ready()
        return await tools.irrigate(plants, dose_ml, half=half)

    def emergency_stop(self) -> None:
        """`E` to the firmware now and every GPIO part safe (ToolKit.emergency_stop)."""
        if self.tools is not None:
            self.tools.emergency_stop()
        elif self.link is not None:
            with contextlib.suppress(Exception):
                self.link.emergency_stop()

    async def travel_over(self, point_cm: Sequence[float], *, half: str) -> None:
        """Tool-safe travel (tool raised, shears stowed) with the head over `point_cm`."""
        tools = await self.ready()
        x_mm, y_mm = tools.transform(half).to_gantry_mm(point_cm)
        await tools.motion.travel_xy(x_mm, y_mm)

    def head_cm(self, half: str) -> tuple[float, float] | None:
        """The head's bed position from the firmware's last reported position."""
        position = self.position_mm()
        if position is None or self.tools is None:
            return None
        x_cm, y_cm = self.tools.transform(half).to_bed_cm(position[:2])
        return float(x_cm), float(y_cm)

    def abort_motion(self) -> None:
        """`@` to the firmware: the move in progress stops (MoveAborted); the tool
        sequence's recovery then turns the blade off and raises the tool."""
        if self.link is not None:
            with contextlib.suppress(Exception):
                self.link.abort()

    async def unlock(self) -> None:
        """F09 once the link is up again (at most `hardware.link_wait_s`); home again when
        the position was lost meanwhile."""
        assert self.gantry is not None and self.link is not None
        await self.link.wait_ready(self.config.hardware.link_wait_s)
        await self.gantry.unlock()
        if not self.gantry.position_known and self.config.hardware.home_at_start:
            await self.gantry.home("zyx")

    def position_mm(self) -> tuple[float, float, float] | None:
        """The last position the firmware reported, mm."""
        if self.link is None or self.link.position is None:
            return None
        return self.link.position.as_tuple()

    def tool_on_mount(self) -> str | None:
        """The tool on the UTM (ToolKit.tool_on_mount); None before the tools are up."""
        return self.tools.tool_on_mount if self.tools is not None else None

    async def name_tool(self, name: str | None) -> str | None:
        """ToolKit.name_tool, once the link is ready."""
        return await (await self.ready()).name_tool(name)

    def on_tool_change(self, hook: Callable[[str, str | None], Awaitable[None]]) -> None:
        """Await `hook(event, tool)` at every mount event of the rack."""
        self._need().rack.on_change = hook

    async def return_tool(self) -> PartRecord:
        """ToolKit.return_tool, once the link is ready."""
        return await (await self.ready()).return_tool()

    def on_link_state(self, listener: Callable[[str], None]) -> None:
        """Forward link state changes (LinkState values) to `listener`; an e-stop the link
        made itself (LINK_ESTOP_CAUSES) is "recovering": the next action clears it."""
        link = self.link
        if link is None:
            return

        def forward(state: LinkState) -> None:
            if state == LinkState.ESTOPPED and link.estop_cause in LINK_ESTOP_CAUSES:
                listener("recovering")
            else:
                listener(state.value)

        link.add_state_listener(forward)

    async def close(self) -> None:
        """Tools safe and closed (blades off, water off, shears stowed), link and emulator
        closed. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self.tools is not None:
            await self.tools.shutdown()
        for unwire in self._unwire:
            with contextlib.suppress(Exception):
                unwire()
        if self.rack_twin is not None:
            self.rack_twin.close()
        if self.link is not None:
            await self.link.close()
        if self.server is not None:
            await self.server.stop()
        if self._link_dir is not None:
            self._link_dir.cleanup()
