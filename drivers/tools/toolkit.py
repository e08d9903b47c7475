"""The hardware actions: `prune()` and `irrigate()`, with the safety around them.

Longer than 400 lines: both sequences share one safety path (make safe, recover, the
e-stop, the rack and the motion rules), which is the point of keeping them together.

`ToolKit` owns the parts (rotary motor, shears, nozzle, depth sensor), the tool rack and
the tool-safe motion, all on one started `Gantry`. Example::

    async with ToolKit(gantry, ToolsConfig()) as tools:
        record = await tools.prune((40.0, 60.0), (52.0, 60.0), "shears")
        await tools.irrigate({"kale-1": (30.0, 30.0), "borage-1": (90.0, 40.0)})

Prune (`tool` "rotary" or "shears"; cm in the bed half `half`):

    rotary  choose the variant (cutting axis closest to orthogonal to centre->point), have it
            mounted, travel at the safe height with the sensor over the point, measure d,
            travel with the tool over the point, motor on, lower to d + overshoot (bounded
            by the soil limit), raise, motor off (return the tool with return_after_cut)
    shears  have no tool on the UTM, travel, measure d, set the cut angle (orthogonal to
            centre->point), travel with the shears over the point, tilt vertical, lower,
            close, reopen, raise, stow

Safety: after every sequence, on any exception, on cancellation of the task, the motor is
off, the valve closed, the closer stopped and the shears stowed (each action tried even
if another fails), and the tool is raised to the safe height when the gantry still moves.
`emergency_stop()` sends the firmware's `E` (which zeroes every written board pin and
detaches its servos) and drives every GPIO part safe at once; an e-stop the link reports
does the latter too. `shutdown()` (or leaving the `async with`) is the explicit shutdown
path; `close_now()` is its synchronous last resort (signal handlers, atexit).
"""

from __future__ import annotations

import asyncio
import atexit
import contextlib
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NoReturn

from drivers.farmbot.errors import EmergencyStopped, FarmbotError, LinkLost
from drivers.farmbot.gantry import Gantry
from drivers.farmbot.link import LinkState
from drivers.tools.config import ToolsConfig
from drivers.tools.depth import DepthReading, DepthSensor
from drivers.tools.errors import (
    DepthOutOfRange,
    SequenceFailed,
    ToolConfigError,
    ToolMountError,
)
from drivers.tools.geometry import (
    BedTransform,
    cut_height,
    growth_vector,
    orthogonality_deg,
    rotary_cut_axis,
    shears_cut_angle_deg,
)
from drivers.tools.motion import SafeMotion
from drivers.tools.outputs import (
    SERVO_STOP_DEG,
    FirmwareSwitch,
    build_analog_input,
    build_angle_servo,
    build_speed_servo,
    build_switch,
    make_pin_factory,
)
from drivers.tools.parts import Nozzle, RotaryPruner, Shears, tool_pin_guards
from drivers.tools.rack import UNKNOWN, ToolRack
from drivers.tools.records import (
    IrrigationRecord,
    Outcome,
    PartRecord,
    PlantDose,
    PruneRecord,
    StepLog,
)

log = logging.getLogger(__name__)
APPROACH_CLEARANCE_CM = 2.0
TOOLS = ("rotary", "shears")
Point = tuple[float, float]


def firmware_parameters(config: ToolsConfig) -> dict[int, int]:
    """Firmware parameters the tools need uploaded after every reset (the pin guards of the
    valve and the rotary motor). Merge them into `LinkConfig.parameters`.
    """
    return tool_pin_guards(config)


def safe_outputs(config: ToolsConfig) -> tuple[dict[int, int], dict[int, int]]:
    """The tools' outputs on firmware pins in their safe states, for
    `LinkConfig.safe_pins` (pin -> value: motor off, valve closed) and
    `LinkConfig.safe_servos` (pin -> degrees: closer stopped, shears stowed): the link
    writes them first on every fresh link, before any move or homing."""
    pins: dict[int, int] = {}
    for output in (config.rotary.motor, config.nozzle.valve):
        if output.kind == "firmware":
            pins[output.pin] = 0 if output.active_high else 1
    servos: dict[int, int] = {}
    shears = config.shears
    for servo, angle_deg in ((shears.closer, SERVO_STOP_DEG), (shears.tilt, shears.tilt_stowed_deg),
                             (shears.angle, shears.angle_stowed_deg)):
        if servo.kind == "firmware":
            servos[servo.pin] = round(angle_deg)
    return pins, servos


def short_path(start: Point, points: Sequence[Point]) -> list[int]:
    """A short visiting order of `points` from `start`: nearest neighbour, then 2-opt.

    Returns the indices of `points` in visiting order (an open path, not a tour).
    """
    n = len(points)
    if n == 0:
        return []
    left = list(range(n))
    order: list[int] = []
    here = start
    while left:
        nearest = min(left, key=lambda i: math.dist(here, points[i]))
        order.append(nearest)
        left.remove(nearest)
        here = points[nearest]

    def at(k: int) -> Point:
        return start if k < 0 else points[order[k]]

    improved = True
    while improved:
        improved = False
        for i in range(n - 1):
            for j in range(i + 1, n):
                # reverse order[i..j]: edges (i-1, i) and (j, j+1) become (i-1, j) and (i, j+1)
                before = math.dist(at(i - 1), at(i))
                after = math.dist(at(i - 1), at(j))
                if j + 1 < n:
                    before += math.dist(at(j), at(j + 1))
                    after += math.dist(at(i), at(j + 1))
                if after < before - 1e-9:
                    order[i : j + 1] = reversed(order[i : j + 1])
                    improved = True
    return order


class ToolKit:
    """The pruning tools, the nozzle, the depth sensor and the rack on one gantry.

    `pin_factory`: the gpiozero pin factory for GPIO parts (default: from
    `config.gpio_factory` or $GPIOZERO_PIN_FACTORY; only made when a part is on GPIO).
    `time_scale`: machine seconds per real second of the waits (spin-up, doses, the
    shears' closing): the firmware emulator's time scale on the twin, 1 on a machine.
    """

    def __init__(self, gantry: Gantry, config: ToolsConfig, *, pin_factory: Any = None,
                 time_scale: float = 1.0) -> None:
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ToolConfigError(f"time_scale must be a number > 0, got {time_scale}")
        self.gantry = gantry
        self.config = config
        self.time_scale = time_scale
        uses_gpio = any(
            part.kind == "gpio"
            for part in (config.rotary.motor, config.nozzle.valve, config.shears.tilt,
                         config.shears.angle, config.shears.closer)
        ) or config.depth.input.kind == "mcp3008"
        if pin_factory is None and uses_gpio:
            pin_factory = make_pin_factory(config.gpio_factory)
        self.pin_factory = pin_factory
        self._parts: list[Any] = []
        self._estop = asyncio.Event()  # set by an e-stop: the waits of a sequence end at once
        self._reprepare = False  # set when the firmware reset or the port came back
        self._sequence = asyncio.Lock()  # one sequence at a time
        try:
            self.rotary = RotaryPruner(self._add(build_switch(
                "rotary motor", config.rotary.motor, gantry=gantry, pin_factory=pin_factory)),
                config.rotary)
            self.nozzle = Nozzle(self._add(build_switch(
                "water valve", config.nozzle.valve, gantry=gantry, pin_factory=pin_factory)),
                config.nozzle, sleep=self.pause, time_scale=time_scale)
            self.shears = Shears(
                self._add(build_angle_servo("shears tilt", config.shears.tilt, gantry=gantry,
                                            pin_factory=pin_factory)),
                self._add(build_angle_servo("shears angle", config.shears.angle, gantry=gantry,
                                            pin_factory=pin_factory)),
                self._add(build_speed_servo("shears closer", config.shears.closer,
                                            gantry=gantry, pin_factory=pin_factory)),
                config.shears, sleep=self.pause,
            )
            self.depth = DepthSensor(self._add(build_analog_input(
                "depth sensor", config.depth.input, gantry=gantry, pin_factory=pin_factory)),
                config.depth)
        except BaseException:
            self.close_now()
            raise
        self.motion = SafeMotion(gantry, lambda: self.shears.stowed, config.travel_speed_pct)
        self.rack = ToolRack(self.motion, config.slots(), config.tool_verification_pin)
        self._closed = False
        self._remove_listener = gantry.link.add_state_listener(self._on_link_state)
        atexit.register(self.close_now)

    def _add(self, part: Any) -> Any:
        self._parts.append(part)
        return part

    # -- life cycle --------------------------------------------------------------------------

    async def __aenter__(self) -> ToolKit:
        await self.prepare()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.shutdown()

    async def prepare(self, mounted: str | None = None) -> None:
        """Pins in their modes and safe states, the valve's pin guard, the shears stowed,
        and what is on the UTM settled (`mounted`: which tool it is if the pin sees one).

        A tool on the UTM that nobody named leaves `rack.mounted` unknown ("?"): the tools
        are safe, and sequences that need the rack fail until name_tool() names it."""
        for part in self._parts:
            await part.prepare()
        await self.rotary.prepare(self.gantry)
        await self.nozzle.prepare(self.gantry)
        await self.shears.stow()
        await self.rack.prepare()
        try:
            await self.rack.identify(mounted)
        except ToolMountError as exc:
            log.error("%s", exc)

    @property
    def tool_on_mount(self) -> str | None:
        """The tool on the UTM: its name, None for none, "?" when which one is unknown."""
        return self.rack.mounted

    async def name_tool(self, name: str | None) -> str | None:
        """The operator names the tool on the UTM (None: none), checked with the tool
        verification pin (ToolMountError when it says otherwise), between sequences."""
        async with self._sequence:
            return await self.rack.name(name)

    async def return_tool(self) -> PartRecord:
        """Put the tool on the UTM back in its slot (nothing to do without one); the record.
        A mount or unmount cut short is settled first (ToolRack.identify). EmergencyStopped
        while e-stopped; SequenceFailed (with the record) when a step fails, or while which
        tool is on the UTM is unknown."""
        async with self._sequence:
            await self._start_sequence()
            steps = StepLog(log, "return the tool")
            tool = self.rack.mounted
            try:
                if tool == UNKNOWN:
                    async with steps.step("identify tool", was_moving=self.rack.in_transit):
                        tool = await self.rack.identify()
                if tool is not None:
                    async with steps.step("return tool", tool=tool):
                        await self.rack.unmount()
            except BaseException as exc:
                await self._failed(steps, exc, f"returning {tool}", lambda o, e: PartRecord(
                    "rack", steps.started_at, steps.elapsed_s(), o, tuple(steps.steps), e))
            return PartRecord("rack", steps.started_at, steps.elapsed_s(), "done",
                              tuple(steps.steps))

    async def make_safe(self) -> list[str]:
        """Motor off, valve closed, closer stopped, shears stowed; each tried. The failures."""
        failures = []
        for what, action in (
            ("rotary motor off", self.rotary.make_safe),
            ("valve closed", self.nozzle.make_safe),
            ("shears stowed", self.shears.stow),
        ):
            try:
                await action()
            except Exception as exc:
                failures.append(f"{what}: {exc}")
                log.error("making safe: %s failed: %s", what, exc)
        if failures:
            self.force_safe_now()
        return failures

    def force_safe_now(self) -> None:
        """Synchronously drive every GPIO part safe (firmware parts: see emergency_stop)."""
        for guarded in (getattr(self, "rotary", None), getattr(self, "nozzle", None)):
            try:  # absent when construction failed early; a failure spares the rest
                if guarded is not None:
                    guarded.force_safe_now()
            except Exception:
                log.exception("forcing %s safe failed", guarded)
        for part in self._parts:
            try:
                part.force_safe_now()
            except Exception:
                log.exception("forcing %s safe failed", part)

    def emergency_stop(self) -> None:
        """E-stop now: `E` to the firmware (board pins to 0, servos detached, motors off) and
        every GPIO part safe; a sequence waiting (spin-up, closing, dosing) stops at once.
        Moves and firmware writes fail until gantry.unlock()."""
        self._estop.set()
        try:
            self.gantry.emergency_stop()
        except LinkLost:
            log.critical("e-stop: the link is down; the firmware gets E when it is back")
        finally:
            self.force_safe_now()

    async def shutdown(self) -> None:
        """The explicit shutdown: everything safe (firmware parts too, while the link is up),
        then every GPIO device closed. Idempotent."""
        if self._closed:
            return
        with contextlib.suppress(Exception):
            await asyncio.shield(self.make_safe())
        self.close_now()

    def close_now(self) -> None:
        """Synchronous last resort: GPIO parts safe and closed (idempotent)."""
        self.force_safe_now()
        for part in self._parts:
            with contextlib.suppress(Exception):
                part.close()
        if getattr(self, "_remove_listener", None) is not None:
            with contextlib.suppress(ValueError):
                self._remove_listener()
            self._remove_listener = None
        self._closed = True
        atexit.unregister(self.close_now)

    def _on_link_state(self, state: LinkState) -> None:
        if state == LinkState.ESTOPPED:
            log.warning("the link is e-stopped: GPIO parts driven safe")
            self._estop.set()
            self._reprepare = True  # the firmware detached its servos
            self.force_safe_now()
        elif state in (LinkState.CONNECTING, LinkState.CONFIGURING):
            self._reprepare = True  # a reset forgets pin modes and detaches the servos
        elif state == LinkState.READY and self._reprepare:
            # the link wrote its safe pins before anything else: the outputs are off
            safe_pins = self.gantry.link.config.safe_pins
            for part in self._parts:
                if isinstance(part, FirmwareSwitch) and part.pin in safe_pins:
                    part.is_on = False

    async def pause(self, seconds: float) -> None:
        """Wait `seconds` (machine time: divided by `time_scale` against an emulator that
        runs faster) within a sequence; EmergencyStopped at once on an e-stop."""
        try:
            await asyncio.wait_for(self._estop.wait(), seconds / self.time_scale)
        except TimeoutError:
            return
        raise EmergencyStopped("e-stop: the sequence stopped", code=1)

    async def _start_sequence(self) -> None:
        """Refuse to start while e-stopped; clear an e-stop that unlock() has lifted; after
        a firmware reset or reconnect, prepare the pins again."""
        if self.gantry.link.estop_latched:
            raise EmergencyStopped("e-stopped: unlock the gantry before a sequence", code=1)
        self._estop.clear()
        if self._reprepare:
            log.warning("the firmware reset or reconnected since the last sequence: "
                        "preparing the tools again")
            self._reprepare = False
            mounted = self.rack.mounted
            await self.prepare(None if mounted in (None, UNKNOWN) else mounted)

    # -- helpers -----------------------------------------------------------------------------

    def transform(self, half: str) -> BedTransform:
        """The bed-to-gantry transform of bed half `half`."""
        try:
            return BedTransform.of(half, self.config.halves[half])
        except KeyError:
            raise ToolConfigError(
                f"unknown bed half {half!r} (configured: {sorted(self.config.halves)})"
            ) from None

    async def _failed(self, steps: StepLog, exc: BaseException, what: str,
                      record_of: Callable[[Outcome, str], Any]) -> NoReturn:
        """A sequence stopped by `exc`: recover (everything safe), then re-raise a
        cancellation as it is, anything else as SequenceFailed with the record
        `record_of(outcome, error)`."""
        error = f"{type(exc).__name__}: {exc}"
        failed_step = steps.current or "?"
        outcome = await self.recover(steps, exc)
        record = record_of(outcome, error)
        log.error("%s %s at step %s: %s", what, outcome, failed_step, error)
        if isinstance(exc, asyncio.CancelledError):
            raise exc
        raise SequenceFailed(f"{what} {outcome} at step {failed_step!r}: {exc}", record) from exc

    async def recover(self, steps: StepLog, exc: BaseException) -> Outcome:
        """After `exc` stopped a sequence: make safe (shielded against a second
        cancellation, recorded as a step of `steps`), raise the tool if the gantry still
        moves; the outcome ("failed", "cancelled" or "estopped")."""
        estopped = isinstance(exc, EmergencyStopped) or self.gantry.link.estop_latched
        if estopped:
            self.force_safe_now()

        async def recover() -> None:
            async with steps.step("make safe") as detail:
                detail["failures"] = await self.make_safe()
            if not estopped and not self.gantry.link.estop_latched:
                try:
                    await self.motion.raise_to_safe()
                except FarmbotError as raise_exc:
                    log.error("could not raise the tool after the failure: %s", raise_exc)

        task = asyncio.ensure_future(recover())
        while not task.done():
            try:
                await asyncio.shield(task)
            except asyncio.CancelledError:
                continue
            except Exception:
                log.exception("recovery after a failed sequence failed")
                break
        if isinstance(exc, asyncio.CancelledError):
            return "cancelled"
        return "estopped" if estopped else "failed"

    # -- prune -------------------------------------------------------------------------------

    async def prune(
        self,
        plant_center_cm: Sequence[float],
        point_cm: Sequence[float],
        tool: str,
        *,
        half: str = "left",
    ) -> PruneRecord:
        """Cut at `point_cm` of the plant centred at `plant_center_cm` (cm in bed half `half`)
        with `tool` ("rotary" or "shears"); the record of every step. One sequence runs at
        a time (a second call waits).

        Raises ToolConfigError (nothing moved) for an unknown tool or half, a point outside
        the half or on the centre; EmergencyStopped while e-stopped; SequenceFailed (with
        .record) when a step fails, after making everything safe; CancelledError when the
        task is cancelled (also made safe).
        """
        async with self._sequence:
            return await self._prune(plant_center_cm, point_cm, tool, half)

    async def _prune(
        self, plant_center_cm: Sequence[float], point_cm: Sequence[float], tool: str, half: str
    ) -> PruneRecord:
        if tool not in TOOLS:
            raise ToolConfigError(f"unknown tool {tool!r}: use one of {list(TOOLS)}")
        transform = self.transform(half)
        try:
            center = (float(plant_center_cm[0]), float(plant_center_cm[1]))
            point = (float(point_cm[0]), float(point_cm[1]))
            growth_vector(center, point)
            point_mm = transform.to_gantry_mm(point)
        except (ValueError, TypeError, IndexError) as exc:
            raise ToolConfigError(f"prune: {exc}") from None
        await self._start_sequence()
        steps = StepLog(log, f"prune {tool} at {point} cm")
        found: dict[str, Any] = {}
        variant: str | None = None
        outcome: Outcome = "done"
        error: str | None = None
        try:
            if tool == "rotary":
                axis = rotary_cut_axis(center, point)
                variant = next(name for name, v in self.config.rotary.variants.items()
                               if v.cut_axis == axis)
                geometry = self.config.rotary.variants[variant].geometry
                found["orthogonality_deg"] = orthogonality_deg(axis, center, point)
                async with steps.step("mount", tool=variant, cut_axis=axis) as detail:
                    detail["actions"] = await self.rack.ensure(variant)
            else:
                geometry = self.config.shears.geometry
                found["cut_angle_deg"] = shears_cut_angle_deg(center, point)
                async with steps.step("clear utm") as detail:
                    detail["actions"] = await self.rack.ensure(None)
            depth = self.config.depth
            sensor_xy = (point_mm[0] - depth.sensor_dx_mm, point_mm[1] - depth.sensor_dy_mm)
            async with steps.step("travel to measure", x_mm=sensor_xy[0], y_mm=sensor_xy[1]):
                await self.motion.travel_xy(*sensor_xy)
            z_measure = self.motion.z_safe_mm
            async with steps.step("measure depth") as detail:
                reading, z_measure = await self._measure_depth(z_measure, detail)
                found["depth_cm"], found["depth_raw"] = reading.cm, reading.raw
                found["z_measure_mm"] = z_measure
                detail.update(depth_cm=reading.cm, raw=reading.raw, samples=list(reading.samples),
                              z_mm=z_measure)
            height = cut_height(
                z_measure, reading.cm, sensor_above_tip_mm=geometry.sensor_above_tip_mm,
                overshoot_cm=self.config.cut_overshoot_cm, z_soil_mm=self.gantry.limits.z_soil_mm,
            )
            found["z_cut_mm"], found["clamped_at_soil"] = height.z_mm, height.clamped_at_soil
            if tool == "shears":
                async with steps.step("orient", cut_angle_deg=found["cut_angle_deg"]) as detail:
                    found["servo_angle_deg"] = await self.shears.orient(found["cut_angle_deg"])
                    detail["servo_angle_deg"] = found["servo_angle_deg"]
            tool_xy = (point_mm[0] - geometry.tip_dx_mm, point_mm[1] - geometry.tip_dy_mm)
            async with steps.step("travel to cut", x_mm=tool_xy[0], y_mm=tool_xy[1]):
                await self.motion.travel_xy(*tool_xy)
            if tool == "rotary":
                await self._cut_rotary(steps, height.z_mm, z_measure)
                if self.config.rotary.return_after_cut:
                    async with steps.step("return tool", tool=variant):
                        await self.rack.unmount()
            else:
                await self._cut_shears(steps, height.z_mm)
            async with steps.step("make safe") as detail:
                detail["failures"] = await self.make_safe()
        except BaseException as exc:
            await self._failed(steps, exc, f"prune with {tool} at {point} cm", lambda o, e: (
                self._prune_record(tool, variant, half, center, point, point_mm, steps, o,
                                   found, e)))
        return self._prune_record(tool, variant, half, center, point, point_mm, steps, outcome,
                                  found, error)

    async def _measure_depth(self, z_mm: float, detail: dict[str, Any]
                             ) -> tuple[DepthReading, float]:
        """The depth reading and the carriage z it was taken at: a canopy beyond the
        sensor's range is measured again from lower down (DepthConfig.max_descents)."""
        config = self.config.depth
        floor_mm = self.gantry.limits.z_soil_mm
        descents = []
        while True:
            try:
                return await self.depth.measure(), z_mm
            except DepthOutOfRange as exc:
                too_far = exc.cm is None or exc.cm > config.max_cm
                lower = max(z_mm - 10.0 * config.descent_cm, floor_mm)
                if not too_far or len(descents) >= config.max_descents or lower >= z_mm:
                    if descents:
                        raise DepthOutOfRange(f"{exc} (also after lowering to {descents} mm)",
                                              raw=exc.raw, cm=exc.cm) from None
                    raise
                await self.motion.move_z(lower)
                z_mm = lower
                descents.append(round(lower, 1))
                detail["descents_mm"] = descents

    async def _cut_rotary(self, steps: StepLog, z_cut_mm: float, z_measure_mm: float) -> None:
        config = self.config.rotary
        # at full speed down to APPROACH_CLEARANCE_CM above the canopy top, then into it at
        # the cut speed: a slow z move all the way down would outlast the firmware's timeout
        z_approach = min(z_measure_mm, z_cut_mm + 10.0 * (self.config.cut_overshoot_cm
                                                            + APPROACH_CLEARANCE_CM))
        async with steps.step("motor on", spin_up_s=config.spin_up_s):
            await self.rotary.spin(True)
            await self.pause(config.spin_up_s)
        if z_approach < z_measure_mm:
            async with steps.step("approach", z_mm=z_approach) as detail:
                await self.motion.move_z(z_approach)
                # a long wait on the way (a lost reply) may have outlasted the motor's pin
                # guard: the blade spins when it goes into the canopy, or it does not go
                if not await self.rotary.spinning():
                    log.warning("the rotary motor stopped before the cut (its pin guard, "
                                "motor_max_on_s %.0f s?): on again above the canopy",
                                config.motor_max_on_s)
                    detail["motor_restarted"] = True
                    await self.rotary.spin(True)
                    await self.pause(config.spin_up_s)
        async with steps.step("lower", z_mm=z_cut_mm):
            await self.motion.move_z(z_cut_mm, config.cut_speed_pct)
        async with steps.step("raise", z_mm=self.motion.z_safe_mm):
            await self.motion.raise_to_safe()
        async with steps.step("motor off"):
            await self.rotary.spin(False)

    async def _cut_shears(self, steps: StepLog, z_cut_mm: float) -> None:
        async with steps.step("tilt", tilt_deg=self.config.shears.tilt_cutting_deg):
            await self.shears.tilt_to_cut()
        async with steps.step("lower", z_mm=z_cut_mm):
            await self.motion.move_z(z_cut_mm)
        async with steps.step("close and reopen") as detail:
            detail["close_s"], detail["reopen_s"] = await self.shears.close_and_reopen()
        async with steps.step("raise", z_mm=self.motion.z_safe_mm):
            await self.motion.raise_to_safe()
        async with steps.step("stow"):
            await self.shears.stow()

    def _prune_record(self, tool: str, variant: str | None, half: str, center: Point,
                      point: Point, point_mm: Point, steps: StepLog, outcome: Outcome,
                      found: dict[str, Any], error: str | None) -> PruneRecord:
        return PruneRecord(
            tool=tool, variant=variant, half=half, plant_center_cm=center, point_cm=point,
            point_mm=point_mm, started_at=steps.started_at, duration_s=steps.elapsed_s(),
            outcome=outcome, steps=tuple(steps.steps), error=error, **found,
        )

    # -- irrigate ----------------------------------------------------------------------------

    async def irrigate(
        self,
        plants: Mapping[str, Sequence[float]] | Sequence[Sequence[float]],
        dose_ml: float | None = None,
        *,
        half: str = "left",
    ) -> IrrigationRecord:
        """Water every plant (id -> centre cm, or a list of centres) with `dose_ml` mL each
        (default NozzleConfig.dose_ml), visiting them in a short path order.

        The nozzle is mounted first when it has a slot. Raises ToolConfigError (nothing
        moved) for a bad dose, half or centre; EmergencyStopped while e-stopped;
        SequenceFailed with the record (valve closed) when a step fails.
        """
        async with self._sequence:
            return await self._irrigate(plants, dose_ml, half)

    async def _irrigate(
        self,
        plants: Mapping[str, Sequence[float]] | Sequence[Sequence[float]],
        dose_ml: float | None,
        half: str,
    ) -> IrrigationRecord:
        dose = self.config.nozzle.dose_ml if dose_ml is None else dose_ml
        named = dict(plants) if isinstance(plants, Mapping) else {
            str(n): c for n, c in enumerate(plants)}
        transform = self.transform(half)
        try:
            open_s = self.nozzle.open_time_s(dose)
        except ToolConfigError as exc:
            raise ToolConfigError(f"irrigate: {exc}") from None
        centers: dict[str, Point] = {}
        targets: dict[str, Point] = {}
        for name, center in named.items():
            try:
                centers[name] = (float(center[0]), float(center[1]))
                targets[name] = transform.to_gantry_mm(centers[name])
            except (ValueError, TypeError, IndexError) as exc:
                raise ToolConfigError(f"irrigate: plant {name!r}: {exc}") from None
        geometry = self.config.nozzle.geometry
        await self._start_sequence()
        steps = StepLog(log, f"irrigate {len(named)} plants")
        if not targets:
            return self._irrigation_record(half, [], [], 0.0, steps, "done", None)
        doses: list[PlantDose] = []
        names = list(targets)
        outcome: Outcome = "done"
        error: str | None = None
        order: list[str] = []
        path_mm = 0.0
        try:
            async with steps.step("mount nozzle") as detail:
                detail["actions"] = await self.rack.ensure(
                    "nozzle" if self.config.nozzle.slot is not None else None)
            here = await self.motion.here()
            start = (here.x_mm, here.y_mm)
            order = [names[i] for i in short_path(start, [targets[n] for n in names])]
            previous = start
            for name in order:
                target = targets[name]
                path_mm += math.dist(previous, target)
                previous = target
                xy = (target[0] - geometry.tip_dx_mm, target[1] - geometry.tip_dy_mm)
                async with steps.step("travel", plant=name, x_mm=xy[0], y_mm=xy[1]):
                    await self.motion.travel_xy(*xy)
                    await self.motion.move_z(self.config.nozzle.dose_z_mm)
                async with steps.step("dose", plant=name, dose_ml=dose, open_s=open_s):
                    given = await self.nozzle.dose(dose)
                doses.append(PlantDose(name, centers[name], given.dose_ml, given.open_s))
            async with steps.step("raise"):
                await self.motion.raise_to_safe()
            async with steps.step("make safe") as detail:
                detail["failures"] = await self.make_safe()
        except BaseException as exc:
            await self._failed(steps, exc, "irrigation", lambda o, e: self._irrigation_record(
                half, order, doses, path_mm, steps, o, e))
        return self._irrigation_record(half, order, doses, path_mm, steps, outcome, error)

    def _irrigation_record(self, half: str, order: list[str], doses: list[PlantDose],
                           path_mm: float, steps: StepLog, outcome: Outcome,
                           error: str | None) -> IrrigationRecord:
        return IrrigationRecord(
            half=half, order=tuple(order), doses=tuple(doses),
            total_ml=sum(d.dose_ml for d in doses), path_mm=path_mm,
            started_at=steps.started_at, duration_s=steps.elapsed_s(), outcome=outcome,
            steps=tuple(steps.steps), error=error,
        )
