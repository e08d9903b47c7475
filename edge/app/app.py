"""`GardenApp`: the asyncio state machine of one garden, and the wiring of its jobs.

It keeps what only it can do: the state machine, the one-action-at-a-time rule, pause /
e-stop / unlock, start and stop, health, and the state document. The jobs are rooms of
their own, each given the app as its `GardenContext`: `command_handler` (MQTT commands),
`schedule_runner` (what is due, what was missed), `irrigation`, `sensing` (capture,
rectify, archive, estimate), `prune_session` (plan, then each cut: servo, cut, verify,
journal) and `operator` (the wait for a correction).

The event loop keeps the serial link, MQTT, the timers and the watchdog alive; heavy work
(ONNX, OpenCV, the simulator, rendering) runs in `Worker`, one thread, whose current job
carries a heartbeat so a stuck job is noticed (`worker_stuck_s`); the journal's calls run
in their own thread (`JournalThread`).

One action runs at a time (irrigating, sensing -> planning -> pruning). Every action has
an idempotency key in the journal (`c<cycle>/d<day>/<plant>/<action>`), recorded `started`
before the hardware moves and `done` / `failed` / `cancelled` when it ends, so that a
restart runs neither a finished cut nor a finished dose again. A cut journals each step as
it starts and ends: one the service died during (`interrupted`) is cut again only if the
blade never reached the leaf, or the on-board camera shows the leaf still there; a dose
whose valve may have opened is not given again (the plant may have had it: over-watering
is the worse error), one that stopped before its valve could open is given. The tool
goes back to its rack at the end of each session and on stop; after a restart, the tool
the journal last mounted is put back.

Pause: the tool step in progress is aborted safely (the tool sequence's own recovery: motor
off, valve closed, shears stowed, tool raised), and the session resumes at that plant
(a cut the pause stopped mid-way is judged as after a restart).
E-stop: `E` is written at once (from the MQTT callback, before anything else), the action
is cancelled, and only `unlock` leaves the e-stopped state.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

from drivers.camera import CameraSource
from drivers.farmbot.errors import FarmbotError
from drivers.tools.errors import SequenceFailed
from drivers.tools.rack import UNKNOWN
from edge.app.clock import Clock
from edge.app.command_handler import CommandHandler
from edge.app.config import AppConfig
from edge.app.context import Paused
from edge.app.estimator import StateEstimator
from edge.app.hardware import Machinery
from edge.app.irrigation import IrrigationJob
from edge.app.journal import Journal
from edge.app.journal_thread import JournalThread
from edge.app.machine import AppState, Machine
from edge.app.mqtt import MqttBridge
from edge.app.operator import OperatorDesk
from edge.app.prune_session import PruneSession
from edge.app.reporting import Reporter, Status
from edge.app.schedule import GardenSchedule
from edge.app.schedule_runner import ScheduleRunner
from edge.app.sensing import SensingJob
from edge.app.tool_keeper import ToolKeeper
from edge.app.worker import Worker
from edge.garden.state import GardenState, Placement
from edge.garden.types import ParameterSet
from edge.perception.prunepoints import PrunePointModel
from edge.perception.servo import OnboardCameraModel

log = logging.getLogger(__name__)
T = TypeVar("T")


class GardenApp:
    """One garden's service: schedule, actions, commands, journal and MQTT.

    Parts are injected: `clock` (wall or simulated), `machinery` (started hardware),
    `camera`, `estimator`, `journal`, optionally the prune-point model and the on-board
    camera for servoing; `mqtt` False runs without MQTT. `notify(text)` sends sd_notify
    messages. `missing_measurements`: what a machine not commissioned still needs (it then
    stays not-commissioned).
    """

    def __init__(self, config: AppConfig, *, clock: Clock, machinery: Machinery,
                 camera: CameraSource, estimator: StateEstimator, journal: Journal,
                 placement: Placement, params: ParameterSet,
                 prune_model: PrunePointModel | None = None,
                 onboard: CameraSource | None = None,
                 onboard_model: OnboardCameraModel | None = None, mqtt: bool = True,
                 notify: Callable[[str], None] | None = None,
                 missing_measurements: list[str] | None = None) -> None:
        self.config = config
        self.clock = clock
        self.machinery = machinery
        self.journal = journal
        self.placement = placement
        self.params = params
        self.cycle = config.garden.cycle
        self.schedule = GardenSchedule(config.garden, config.schedule)
        self.machine = Machine()
        self.machine.missing = list(missing_measurements or [])
        self.worker = Worker()
        self.journal_thread = JournalThread(journal)
        self.report = Reporter(clock, self.cycle, self.journal_thread, self._publish_state)
        self.notify = notify or (lambda text: None)
        self._use_mqtt = mqtt and config.mqtt.enabled
        self.mqtt: MqttBridge | None = None
        self.operator = OperatorDesk(self)
        self.tool_keeper = ToolKeeper(self)
        self.sensing = SensingJob(self, camera, estimator)
        self.irrigation = IrrigationJob(self)
        self.pruning = PruneSession(self, self.sensing, self.operator, prune_model=prune_model,
                                    onboard=onboard, onboard_model=onboard_model)
        self.schedule_runner = ScheduleRunner(self)
        self.commands = CommandHandler(self, self._reply, awaiting=self._awaiting)
        self._action: asyncio.Task[Any] | None = None
        self._step: asyncio.Future[Any] | None = None
        self._aborted_step: asyncio.Future[Any] | None = None  # the step a pause aborted
        self._resume = asyncio.Event()
        self._resume.set()
        self.transitioned = asyncio.Event()
        self._tasks: list[asyncio.Task[Any]] = []
        self._stuck_reported = False
        self._link_fault: str | None = None  # why, while in a fault the link caused
        self._clearing: asyncio.Future[None] | None = None
        self.healthy = True
        self.stopped = asyncio.Event()
        self.machine.listen(self._on_transition)

    # -- life cycle ------------------------------------------------------------------------

    async def start(self) -> None:
        """Recover from the journal, connect MQTT, record missed tasks, go idle (or stay
        not-commissioned)."""
        loop = asyncio.get_running_loop()
        if self._use_mqtt:
            self.mqtt = MqttBridge(self.config.mqtt, self.config.garden.id, loop,
                                   self.handle_command)
            self.report.publish_event = self.mqtt.publish_event
            self.report.publish_image = self.mqtt.publish_image
            self.mqtt.start()
        for key in self.journal.mark_interrupted():
            log.warning("action %s was interrupted by the last stop", key)
            self.report.error("journal", f"action {key} was interrupted by the last stop")
        problem = self.sensing.restore_tracker()
        if problem is not None:
            self.report.error("journal", problem)
        self.machinery.on_link_state(self._on_link_state)
        self.schedule_runner.record_missed(self.clock.now())
        await self.journal_thread.run(lambda: None)  # the missed days are written first
        if self.machine.missing:
            log.error("not commissioned: nothing will move until these are measured and "
                      "marked in the configuration: %s", "; ".join(self.machine.missing))
            self.machine.to(AppState.NOT_COMMISSIONED, "not commissioned")
            self.report.event("not commissioned", missing=self.machine.missing)
        else:
            self.machinery.on_tool_change(self.tool_keeper.on_change)
            mounted = await self.tool_keeper.restore()
            if self.machine.state == AppState.STARTING:  # not e-stopped meanwhile (retained)
                self.machine.to(AppState.IDLE, "hardware up")
                if mounted not in (None, UNKNOWN):  # left there by the last run: back to the rack
                    self._begin(self.tool_keeper.put_back("a restart found it on the UTM"))
            else:
                log.warning("%s during the start: it holds until unlock",
                            self.machine.state.value)
        self._tasks = [asyncio.create_task(self.schedule_runner.run(), name="scheduler"),
                       asyncio.create_task(self._health(), name="health")]

    async def stop(self, reason: str = "stop requested") -> None:
        """Stop safely: the action cancelled (its tools made safe), blades off, water off,
        tools stowed, `offline` published, journal closed. Idempotent."""
        if self.machine.state == AppState.STOPPING:
            await self.stopped.wait()
            return
        was = self.machine.state
        self.machine.to(AppState.STOPPING, reason)
        for task in self._tasks:
            task.cancel()
        if self._action is not None and not self._action.done():
            self._action.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await asyncio.wait_for(asyncio.shield(self._action), 30.0)
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        if was not in (AppState.ESTOPPED, AppState.FAULT, AppState.NOT_COMMISSIONED,
                       AppState.STARTING):
            await self._return_tool_on_stop()
        try:
            await self.machinery.close()
        except Exception as exc:
            log.exception("closing the hardware failed")
            self.report.error("hardware", f"closing failed: {exc}")
        self.worker.close()
        self.sensing.camera.close()
        if self.mqtt is not None:
            self._publish_state()
            await asyncio.to_thread(self.mqtt.stop)
        await self.journal_thread.close()
        self.stopped.set()

    async def _return_tool_on_stop(self) -> None:
        """The tool on the UTM back to its rack before the hardware closes (at most
        service.return_tool_s, ToolKeeper.put_back): the next start finds the mount empty."""
        limit_s = self.config.service.return_tool_s
        try:
            await asyncio.wait_for(self.tool_keeper.put_back("the service stopping"), limit_s)
        except TimeoutError:
            log.error("returning the tool took longer than %.0f s: it stays on the UTM (the "
                      "next start returns it)", limit_s)

    # -- state and reporting ---------------------------------------------------------------

    @property
    def status(self) -> Status:
        """What the state reports besides the machine state."""
        return self.report.status

    def state_doc(self) -> dict[str, Any]:
        """The retained state document."""
        now = self.clock.now()
        position = self.machinery.position_mm()
        tool = self.machinery.tool_on_mount()
        status = self.report.status
        return {
            "state": self.machine.state.value,
            "operator_needed": self._operator_needed(tool),
            "tool": tool,
            "missing_measurements": self.machine.missing,
            "paused_from": self.machine.paused_from.value if self.machine.paused_from else None,
            "cycle": self.cycle,
            "cycle_day": self.schedule.day_of(now),
            "action": status.action,
            "plant": status.plant,
            "gantry_mm": None if position is None else dict(zip("xyz", position, strict=True)),
            "last_metrics": status.last_metrics,
            "last_prune": status.last_prune,
            "last_dose": status.last_dose,
            "awaiting_confirmation": status.awaiting_confirmation,
            "last_error": status.last_error,
            "at": now.isoformat(timespec="seconds"),
        }

    def _awaiting(self, doc: dict[str, Any] | None) -> None:
        """A session command waits for cmd/confirm (doc), or no longer (None)."""
        self.report.status.awaiting_confirmation = doc
        self.report.publish_state()

    def _operator_needed(self, tool: str | None) -> str | None:
        """What an operator must do before the garden can go on, None when nothing."""
        if self.machine.state == AppState.NOT_COMMISSIONED:
            return "commission the machine: measure what missing_measurements lists"
        if self.machine.state == AppState.FAULT:
            return (f"{self._link_fault or 'fault'}: the service clears it itself when the "
                    "link is healthy again; if it does not, check the USB cable and the "
                    "board's power, then send cmd/unlock")
        if tool == UNKNOWN:
            return ('a tool is on the UTM but which one is unknown: name it with cmd/tool '
                    '{"mounted": NAME}, or take it off and send {"mounted": null}')
        waiting = self.operator.waiting()
        if waiting:
            return f"servoing failed: correct or skip the cut of {', '.join(waiting)} " \
                   "(cmd/correct)"
        return None

    def _publish_state(self) -> None:
        if self.mqtt is not None:
            self.mqtt.publish_state(self.state_doc())

    def add_event_listener(self, listener: Callable[[dict[str, Any]], None]) -> None:
        """Call `listener(event document)` for every event (as published on MQTT)."""
        self.report.add_listener(listener)

    def _on_transition(self, old: AppState, new: AppState, reason: str) -> None:
        self.transitioned.set()
        self.report.event("transition", old=old.value, new=new.value, reason=reason)
        self._publish_state()

    def _on_link_state(self, state: str) -> None:
        in_link_fault = self.machine.state == AppState.FAULT and self._link_fault is not None
        if state in ("ready", "e-stopped") and in_link_fault:
            if self._clearing is None or self._clearing.done():
                self._clearing = asyncio.ensure_future(self._clear_link_fault())
        elif state == "e-stopped" and self.machine.state not in (AppState.ESTOPPED,
                                                                 AppState.STOPPING):
            self._enter_estop("the firmware reported an e-stop")
        elif state == "fault" and self.machine.state not in (AppState.FAULT, AppState.STOPPING):
            # blades and water off; the e-stop is the app's own, cleared with the fault
            self.machinery.emergency_stop()
            self._cancel_action()
            self._link_fault = "the FarmBot link failed (the firmware stopped answering)"
            self.machine.to(AppState.FAULT, self._link_fault)
            self.report.error("farmbot", "the link is in fault: it reconnects by itself; "
                              "check the cable and the board if it does not")

    async def _clear_link_fault(self, attempts: int = 5, settle_s: float = 1.0) -> None:
        """The link is back after a link fault: unlock the app's own e-stop (F09, home),
        idle again. A board that hung may still act on the `E`s it buffered meanwhile, so
        up to `attempts` tries, `settle_s` apart; then the fault stays, saying what failed."""
        for attempt in range(1, attempts + 1):
            try:
                await self.machinery.unlock()
            except Exception as exc:
                self._link_fault = (f"the FarmBot link came back, but clearing the fault "
                                    f"failed ({attempt} of {attempts} tries): {exc}")
                log.warning("%s", self._link_fault)
                if attempt == attempts or self.machine.state != AppState.FAULT:
                    self.report.error("farmbot", self._link_fault)
                    self._publish_state()
                    return
                await asyncio.sleep(settle_s)
                continue
            break
        if self.machine.state == AppState.FAULT and self._link_fault is not None:
            self._link_fault = None
            self.machine.to(AppState.IDLE, "the FarmBot link is healthy again: fault cleared")

    # -- commands --------------------------------------------------------------------------

    def handle_command(self, name: str, payload: bytes, retained: bool = False) -> None:
        """One MQTT command (called in the loop): see CommandHandler."""
        self.commands.handle(name, payload, retained)

    def _reply(self, name: str, doc: dict[str, Any]) -> None:
        if self.mqtt is not None:
            self.mqtt.reply(name, doc)

    def commanded(self, action: Callable[[int], Awaitable[Any]]) -> Awaitable[Any]:
        """Start a commanded action for today now; the awaitable of its end."""
        day = self.schedule.day_of(self.clock.now())
        return self._await_action(self._begin(action(day)))

    def plant_ids(self) -> set[str]:
        """The ids of the garden's plants."""
        return {p.id for p in self.placement.plants}

    @property
    def busy(self) -> bool:
        """Whether an action (or the clean-up of a cancelled one) is still running."""
        return self._action is not None and not self._action.done()

    @property
    def action_name(self) -> str | None:
        """What the running action is doing now."""
        return self.report.status.action

    async def name_tool(self, mounted: str | None) -> dict[str, Any]:
        """The operator names the tool on the mount (cmd/tool), checked by the machinery."""
        try:
            name = await self.machinery.name_tool(mounted)
        finally:
            self._publish_state()
        self.report.event("tool named", mounted=name)
        return {"mounted": name}

    # -- the actions (each run as the one action by the schedule or a command) -------------

    async def irrigate(self, day: int, plants: list[str] | None = None,
                       dose_ml: float | None = None, *, manual: bool = False) -> dict[str, Any]:
        """Water the garden (IrrigationJob.irrigate)."""
        return await self.irrigation.irrigate(day, plants, dose_ml, manual=manual)

    async def capture_action(self, day: int) -> dict[str, Any]:
        """A capture as the action (SensingJob.capture_action)."""
        return await self.sensing.capture_action(day)

    async def estimate(self, day: int) -> GardenState | None:
        """The day's state (SensingJob.estimate)."""
        return await self.sensing.estimate(day)

    async def prune_session(self, day: int, *, plant: str | None = None,
                            rate: float | None = None, tool: str | None = None,
                            manual: bool = False) -> dict[str, Any]:
        """A prune session (PruneSession.run)."""
        return await self.pruning.run(day, plant=plant, rate=rate, tool=tool, manual=manual)

    # -- pause, resume, e-stop, unlock -----------------------------------------------------

    def pause(self) -> None:
        """Pause: the move of a cut in progress is aborted (`@`), the sequence makes itself
        safe (blade off, tool up), and on resume the cut is made again unless the blade
        had gone through (or may have, and no on-board image shows the leaf still there);
        a dose in progress is finished (a partial dose cannot be topped up exactly); the
        action then waits for resume."""
        was = self.machine.state
        self._resume.clear()
        self.machine.to(AppState.PAUSED, "pause command")
        if was == AppState.PRUNING and self._step is not None and not self._step.done():
            self._aborted_step = self._step
            self.machinery.abort_motion()

    def resume(self) -> None:
        """Carry on where the pause stopped."""
        self.machine.resume("resume command")
        self._resume.set()

    def estop(self, reason: str) -> None:
        """E-stop now (the driver's `E`, GPIO safe), from any state; cancel the action."""
        self._link_fault = None  # an operator's e-stop is cleared only by an operator
        self.machinery.emergency_stop()
        self._enter_estop(reason)

    def _enter_estop(self, reason: str) -> None:
        self._resume.set()
        state = self.machine.state
        # a machine not commissioned opens nothing: it stays not-commissioned
        uncommissioned = state == AppState.NOT_COMMISSIONED or (
            state == AppState.STARTING and bool(self.machine.missing))
        if state != AppState.STOPPING and not uncommissioned:
            self.machine.to(AppState.ESTOPPED, reason)
        self._cancel_action()

    def _cancel_action(self) -> None:
        if self._action is not None and not self._action.done():
            self._action.cancel()

    async def unlock(self) -> dict[str, Any]:
        """Clear the e-stop (F09) or a fault; idle again."""
        await self.machinery.unlock()
        self._link_fault = None
        self.machine.to(AppState.IDLE, "unlock command")
        return {"ok": True}

    # -- the one action ----------------------------------------------------------------------

    async def checkpoint(self) -> None:
        """Wait while paused (an e-stop cancels the action, waiting or not)."""
        await self._resume.wait()

    def _begin(self, coro: Any) -> asyncio.Task[Any]:
        """Make `coro` the one current action now (synchronously, so no other action can
        start in between); RuntimeError when one is running."""
        if self._action is not None and not self._action.done():
            coro.close()
            raise RuntimeError("another action is running")
        action = asyncio.ensure_future(self._ending(coro))
        # cancelled before its first step (an e-stop or a stop right away): close the inner
        # coroutine, which then never ran
        action.add_done_callback(lambda _done: coro.close())
        self._action = action
        return action

    async def _ending(self, coro: Any) -> Any:
        try:
            return await coro
        finally:
            if self.machine.state == AppState.PAUSED:
                self.machine.paused_from = AppState.IDLE  # finished while paused: resume idles
            elif self.machine.state not in (AppState.ESTOPPED, AppState.FAULT,
                                            AppState.STOPPING, AppState.IDLE):
                self.machine.to(AppState.IDLE, "action ended")
            self.report.set_action(None)

    async def run_action(self, coro: Awaitable[Any]) -> Any:
        """Run an action coroutine as the one current action (cancelled by e-stop / stop)."""
        return await self._await_action(self._begin(coro))

    async def _await_action(self, action: asyncio.Future[Any]) -> Any:
        try:
            return await asyncio.shield(action)
        except asyncio.CancelledError:
            if not action.done():
                action.cancel()
            raise

    async def tool_step(self, coro: Awaitable[T]) -> T:
        """Run one tool sequence; one that a pause aborted raises Paused (after the sequence
        made itself safe), any other failure is its own, paused or not; an e-stop or stop
        cancels the whole action."""
        step = asyncio.ensure_future(coro)
        self._step = step
        try:
            return await step
        except (SequenceFailed, FarmbotError) as exc:
            if self._aborted_step is step:
                raise Paused(str(exc)) from exc
            raise
        finally:
            self._step = None
            if self._aborted_step is step:
                self._aborted_step = None

    def why_cancelled(self) -> str:
        """Why the action was cancelled."""
        state = self.machine.state
        return {AppState.ESTOPPED: "e-stopped", AppState.STOPPING: "service stopping",
                AppState.FAULT: "fault"}.get(state, "cancelled")

    # -- health ----------------------------------------------------------------------------

    async def _health(self) -> None:
        """Watch the loop and the worker; ping the systemd watchdog while healthy."""
        tick_s = self.config.service.loop_tick_s
        loop = asyncio.get_running_loop()
        while True:
            before = loop.time()
            await asyncio.sleep(tick_s)
            lag_s = loop.time() - before - tick_s
            busy = self.worker.busy_for_s()
            if busy is not None and busy[1] > self.config.service.worker_stuck_s:
                if not self._stuck_reported:
                    self._stuck_reported = True
                    message = (f"worker job {busy[0]!r} has run {busy[1]:.0f} s (more than "
                               f"{self.config.service.worker_stuck_s:.0f} s): stuck")
                    log.error(message)
                    self.report.error("worker", message)
                self.healthy = False
            else:
                self._stuck_reported = False
                self.healthy = True
            if lag_s > max(1.0, 5 * tick_s):
                log.warning("the event loop was blocked for %.1f s", lag_s)
            if self.healthy:
                self.notify("WATCHDOG=1")
