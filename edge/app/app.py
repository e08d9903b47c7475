"""`GardenApp`: the asyncio state machine of one garden.

The event loop keeps the serial link, MQTT, the timers and the watchdog alive; heavy work
(ONNX, OpenCV, the simulator, rendering) runs in `Worker`, one thread, whose current job
carries a heartbeat so a stuck job is noticed (`worker_stuck_s`).

One action runs at a time (irrigating, sensing -> planning -> pruning). Every action has
an idempotency key in the journal (`c<cycle>/d<day>/<plant>/<action>`), recorded `started`
before the hardware moves and `done` / `failed` / `cancelled` when it ends, so that a
restart runs neither a finished cut nor a finished dose again. A cut the service died
during (`interrupted`) is cut again (cutting the same point twice removes nothing more); a
dose it died during is not given again (the plant may have had it: over-watering is the
worse error) and stays recorded as interrupted.

Pause: the tool step in progress is aborted safely (the tool sequence's own recovery: motor
off, valve closed, shears stowed, tool raised), and the session resumes at that plant.
E-stop: `E` is written at once (from the MQTT callback, before anything else), the action
is cancelled, and only `unlock` leaves the e-stopped state.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import dataclasses
import datetime as dt
import functools
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from drivers.camera import CameraError, CameraSource, Capture
from drivers.farmbot.errors import FarmbotError
from drivers.sim.world import GardenWorld
from drivers.tools.errors import SequenceFailed, ToolError
from drivers.tools.toolkit import short_path
from edge.app.clock import Clock
from edge.app.commands import (
    CommandError,
    CorrectCommand,
    IrrigateCommand,
    PruneCommand,
    ToolCommand,
    parse_command,
    reply,
)
from edge.app.config import AppConfig
from edge.app.estimator import EstimationError, StateEstimator
from edge.app.hardware import Machinery
from edge.app.journal import Journal, action_key
from edge.app.machine import AppState, Machine
from edge.app.mqtt import MqttBridge
from edge.app.planner import PlannedPrune, Sensing, plan_one, plan_session
from edge.app.schedule import GardenSchedule, Occurrence
from edge.garden.cuts import cut_effect
from edge.garden.state import GardenState, Placement
from edge.garden.types import ParameterSet
from edge.perception.prunepoints import PrunePointModel
from edge.perception.rectify import rectify
from edge.perception.servo import Localiser, OnboardCameraModel, check_cut, servo_to

log = logging.getLogger(__name__)
T = TypeVar("T")
CAPTURE_REUSE_S = 300.0  # an estimate uses a capture of the same day at most this old


class WorkerStuck(RuntimeError):
    """A worker job ran longer than allowed."""


class Worker:
    """One worker thread for heavy jobs, with the running job's name and start time."""

    def __init__(self) -> None:
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="pp-worker")
        self.job: str | None = None
        self.job_started: float | None = None  # time.monotonic()
        self._lock = threading.Lock()

    async def run(self, name: str, fn: Callable[..., T], *args: Any) -> T:
        """Run `fn(*args)` in the worker thread; the loop stays free meanwhile."""
        def wrapped() -> T:
            with self._lock:
                self.job, self.job_started = name, time.monotonic()
            try:
                return fn(*args)
            finally:
                with self._lock:
                    self.job, self.job_started = None, None

        return await asyncio.get_running_loop().run_in_executor(self._pool, wrapped)

    def busy_for_s(self) -> tuple[str, float] | None:
        """(job, seconds it has run) for the job in progress."""
        with self._lock:
            if self.job is None or self.job_started is None:
                return None
            return self.job, time.monotonic() - self.job_started

    def close(self) -> None:
        """Stop taking jobs (a running one finishes in its thread)."""
        self._pool.shutdown(wait=False, cancel_futures=True)


class Paused(Exception):
    """The current tool step was aborted by a pause."""


@dataclass
class Status:
    """What `.../state` reports besides the machine state."""

    action: str | None = None
    plant: str | None = None
    last_error: str | None = None
    last_metrics: dict[str, Any] | None = None


class GardenApp:
    """One garden's service: schedule, actions, commands, journal and MQTT.

    Parts are injected: `clock` (wall or simulated), `machinery` (started hardware),
    `camera`, `estimator`, `journal`, optionally `twin` (the simulated garden behind a twin
    camera) and `mqtt_factory` (None: no MQTT). `notify(text)` sends sd_notify messages.
    """

    def __init__(self, config: AppConfig, *, clock: Clock, machinery: Machinery,
                 camera: CameraSource, estimator: StateEstimator, journal: Journal,
                 placement: Placement, params: ParameterSet, twin: GardenWorld | None = None,
                 prune_model: PrunePointModel | None = None,
                 onboard: CameraSource | None = None,
                 onboard_model: OnboardCameraModel | None = None, mqtt: bool = True,
                 notify: Callable[[str], None] | None = None,
                 missing_measurements: list[str] | None = None) -> None:
        self.config = config
        self.clock = clock
        self.machinery = machinery
        self.camera = camera
        self.estimator = estimator
        self.journal = journal
        self.placement = placement
        self.params = params
        self.twin = twin
        self.prune_model = prune_model
        self.onboard = onboard
        self.onboard_model = onboard_model
        self._sensing: Sensing | None = None
        self._localiser: tuple[Sensing, Localiser] | None = None  # for the day's image
        # the last on-board image and the bed point the head was commanded over for it
        self._onboard_seen: tuple[tuple[float, float], np.ndarray] | None = None
        self.schedule = GardenSchedule(config.garden, config.schedule)
        self.machine = Machine()
        self.machine.missing = list(missing_measurements or [])
        self.worker = Worker()
        self.status = Status()
        self.cycle = config.garden.cycle
        self.notify = notify or (lambda text: None)
        self._use_mqtt = mqtt and config.mqtt.enabled
        self.mqtt: MqttBridge | None = None
        self._action: asyncio.Task[Any] | None = None
        self._step: asyncio.Task[Any] | None = None
        self._resume = asyncio.Event()
        self._resume.set()
        self._transitioned = asyncio.Event()
        self._last_capture: tuple[int, dt.datetime, Capture] | None = None
        self._tasks: list[asyncio.Task[Any]] = []
        self._spawned: set[asyncio.Task[Any]] = set()
        self._journal_pool = concurrent.futures.ThreadPoolExecutor(
            1, thread_name_prefix="pp-journal")
        self._journal_pool_closed = False
        self._stuck_reported = False
        self._corrections: dict[str, asyncio.Future[tuple[float, float] | None]] = {}
        self._event_listeners: list[Callable[[dict[str, Any]], None]] = []
        self.healthy = True
        self.stopped = asyncio.Event()
        self.machine.listen(self._on_transition)

    # -- life cycle ------------------------------------------------------------------------

    async def start(self) -> None:
        """Recover from the journal, connect MQTT, record missed tasks, go idle."""
        loop = asyncio.get_running_loop()
        if self._use_mqtt:
            self.mqtt = MqttBridge(self.config.mqtt, self.config.garden.id, loop,
                                   self.handle_command)
            self.mqtt.start()
        interrupted = self.journal.mark_interrupted()
        for key in interrupted:
            log.warning("action %s was interrupted by the last stop", key)
            self._error("journal", f"action {key} was interrupted by the last stop")
        self._restore_tracker()
        self.machinery.on_link_state(self._on_link_state)
        self._record_missed(self.clock.now())
        await self._j(lambda: None)  # the missed days are written before the app runs
        if self.machine.missing:
            log.error("not commissioned: nothing will move until these are measured and "
                      "marked in the configuration: %s", "; ".join(self.machine.missing))
            self.machine.to(AppState.NOT_COMMISSIONED, "not commissioned")
            self._event("not commissioned", missing=self.machine.missing)
        else:
            self.machine.to(AppState.IDLE, "hardware up")
        self._tasks = [asyncio.create_task(self._scheduler(), name="scheduler"),
                       asyncio.create_task(self._health(), name="health")]

    async def stop(self, reason: str = "stop requested") -> None:
        """Stop safely: the action cancelled (its tools made safe), blades off, water off,
        tools stowed, `offline` published, journal closed. Idempotent."""
        if self.machine.state == AppState.STOPPING:
            await self.stopped.wait()
            return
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
        try:
            await self.machinery.close()
        except Exception as exc:
            log.exception("closing the hardware failed")
            self._error("hardware", f"closing failed: {exc}")
        self.worker.close()
        self.camera.close()
        if self.mqtt is not None:
            self._publish_state()
            await asyncio.to_thread(self.mqtt.stop)
        await self._j(self.journal.close)
        self._journal_pool_closed = True
        self._journal_pool.shutdown(wait=True)
        self.stopped.set()

    # -- the journal, off the loop ---------------------------------------------------------

    async def _j(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """Run a journal call in the journal's thread: its fsync (synchronous=FULL) never
        blocks the loop, so an e-stop is never held up behind a write."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._journal_pool,
                                          functools.partial(fn, *args, **kwargs))

    def _j_soon(self, fn: Callable[..., Any], *args: Any) -> None:
        """Queue a journal write from synchronous code (kept in order with _j's)."""
        if self.journal.closed or self._journal_pool_closed:
            return

        def done(future: concurrent.futures.Future[Any]) -> None:
            if future.exception() is not None:
                log.error("journal write failed: %s", future.exception())

        self._journal_pool.submit(fn, *args).add_done_callback(done)

    # -- state and reporting ---------------------------------------------------------------

    def state_doc(self) -> dict[str, Any]:
        """The retained state document."""
        now = self.clock.now()
        position = self.machinery.position_mm()
        tool = self.machinery.tool_on_mount()
        return {
            "state": self.machine.state.value,
            "operator_needed": self._operator_needed(tool),
            "tool": tool,
            "missing_measurements": self.machine.missing,
            "paused_from": self.machine.paused_from.value if self.machine.paused_from else None,
            "cycle": self.cycle,
            "cycle_day": self.schedule.day_of(now),
            "action": self.status.action,
            "plant": self.status.plant,
            "gantry_mm": None if position is None else dict(zip("xyz", position, strict=True)),
            "last_metrics": self.status.last_metrics,
            "last_error": self.status.last_error,
            "at": now.isoformat(timespec="seconds"),
        }

    def _operator_needed(self, tool: str | None) -> str | None:
        """What an operator must do before the garden can go on, None when nothing."""
        if self.machine.state == AppState.NOT_COMMISSIONED:
            return "commission the machine: measure what missing_measurements lists"
        if tool == "?":
            return ('a tool is on the UTM but which one is unknown: name it with cmd/tool '
                    '{"mounted": NAME}, or take it off and send {"mounted": null}')
        waiting = sorted(plant for plant, f in self._corrections.items() if not f.done())
        if waiting:
            return f"servoing failed: correct or skip the cut of {', '.join(waiting)} " \
                   "(cmd/correct)"
        return None

    def _publish_state(self) -> None:
        if self.mqtt is not None:
            self.mqtt.publish_state(self.state_doc())

    def _event(self, event_type: str, **fields: Any) -> None:
        doc = {"type": event_type, "cycle": self.cycle, "at": self.clock.now().isoformat(),
               **fields}
        log.info("event %s", doc)
        if self.mqtt is not None:
            self.mqtt.publish_event(doc)
        for listener in tuple(self._event_listeners):
            try:
                listener(doc)
            except Exception:
                log.exception("event listener failed")

    def add_event_listener(self, listener: Callable[[dict[str, Any]], None]) -> None:
        """Call `listener(event document)` for every event (as published on MQTT)."""
        self._event_listeners.append(listener)

    def _error(self, source: str, message: str, day: int | None = None) -> None:
        self.status.last_error = f"{source}: {message}"
        self._j_soon(self.journal.record_error, source, message, self.cycle, day)
        self._event("error", source=source, message=message, day=day)
        self._publish_state()

    def _on_transition(self, old: AppState, new: AppState, reason: str) -> None:
        self._transitioned.set()
        self._event("transition", old=old.value, new=new.value, reason=reason)
        self._publish_state()

    def _set_action(self, action: str | None, plant: str | None = None) -> None:
        self.status.action, self.status.plant = action, plant
        self._publish_state()

    def _on_link_state(self, state: str) -> None:
        if state == "e-stopped" and self.machine.state not in (AppState.ESTOPPED,
                                                               AppState.STOPPING):
            self._enter_estop("the firmware reported an e-stop")
        elif state == "fault" and self.machine.state not in (AppState.FAULT, AppState.STOPPING):
            self.machinery.emergency_stop()
            self._cancel_action()
            self.machine.to(AppState.FAULT, "the FarmBot link failed")
            self._error("farmbot", "the link is in fault: check the cable and the board")

    # -- commands --------------------------------------------------------------------------

    def handle_command(self, name: str, payload: bytes) -> None:
        """One MQTT command (called in the loop): validate, refuse with a reason, or act."""
        if name == "estop":  # first, before parsing anything: the E goes out now
            self.estop("estop command")
        try:
            command = parse_command(name, payload)
        except CommandError as exc:
            log.warning("malformed command %s: %s (payload %r)", name, exc, payload[:200])
            if name == "estop":  # stopped all the same: say so, and what was wrong
                self._reply(name, reply(name, "done", reason=f"e-stopped; payload ignored: "
                                                              f"{exc}"))
                return
            self._reply(name, reply(name, "error", reason=str(exc)))
            return
        cid = command.id
        if name == "estop":
            self._reply(name, reply(name, "done", cid))
            return
        if name == "correct":
            assert isinstance(command, CorrectCommand)
            self._correct(command)
            return
        refusal = self.machine.refusal(name)
        if refusal is None and name in ("prune", "irrigate", "capture") and \
                self._action is not None and not self._action.done():
            refusal = f"cannot trigger {name}: {self.status.action or 'an action'} is still " \
                      "running; wait until idle"
        if refusal is not None:
            log.info("command %s refused: %s", name, refusal)
            self._reply(name, reply(name, "refused", cid, refusal))
            return
        if name == "pause":
            self.pause()
            self._reply(name, reply(name, "done", cid))
        elif name == "resume":
            self.resume()
            self._reply(name, reply(name, "done", cid))
        elif name == "unlock":
            self._reply(name, reply(name, "accepted", cid))
            self._spawn(name, cid, self.unlock())
        elif name == "capture":
            self._reply(name, reply(name, "accepted", cid))
            self._spawn(name, cid, self._commanded(self._capture_action))
        elif name == "tool":
            assert isinstance(command, ToolCommand)
            self._reply(name, reply(name, "accepted", cid))
            self._spawn(name, cid, self._name_tool(command.mounted))
        elif name == "irrigate":
            assert isinstance(command, IrrigateCommand)
            unknown = [p for p in command.plants or [] if p not in self._plant_ids()]
            if unknown:
                self._reply(name, reply(name, "error", cid, f"unknown plants: {unknown}"))
                return
            self._reply(name, reply(name, "accepted", cid))
            self._spawn(name, cid, self._commanded(
                lambda day: self.irrigate(day, command.plants, command.dose_ml, manual=True)))
        elif name == "prune":
            assert isinstance(command, PruneCommand)
            if command.plant is not None and command.plant not in self._plant_ids():
                self._reply(name, reply(name, "error", cid, f"unknown plant {command.plant!r}"))
                return
            self._reply(name, reply(name, "accepted", cid))
            self._spawn(name, cid, self._commanded(
                lambda day: self.prune_session(day, plant=command.plant, rate=command.rate,
                                               tool=command.tool, manual=True)))

    async def _name_tool(self, mounted: str | None) -> dict[str, Any]:
        try:
            name = await self.machinery.name_tool(mounted)
        finally:
            self._publish_state()
        self._event("tool named", mounted=name)
        return {"mounted": name}

    def _correct(self, command: CorrectCommand) -> None:
        """An operator's answer to a cut waiting after failed servoing: a point or skip."""
        name, cid = "correct", command.id
        waiting = self._corrections.get(command.plant)
        if waiting is None or waiting.done():
            pending = sorted(p for p, f in self._corrections.items() if not f.done())
            self._reply(name, reply(name, "refused", cid,
                                    f"no cut of {command.plant!r} waits for a correction"
                                    f" (waiting: {pending or 'none'})"))
            return
        point = None
        if command.point_cm is not None:
            bed = self.placement.bed
            x, y = command.point_cm
            if not bed.contains(x, y):
                self._reply(name, reply(name, "error", cid,
                                        f"point_cm ({x:g}, {y:g}) is outside the bed"
                                        f" (0-{bed.width_cm:g} x 0-{bed.height_cm:g} cm)"))
                return
            point = (float(x), float(y))
        waiting.set_result(point)
        self._reply(name, reply(name, "done", cid, detail={
            "plant": command.plant, "point_cm": list(point) if point else None,
            "skip": point is None}))

    def _reply(self, name: str, doc: dict[str, Any]) -> None:
        if self.mqtt is not None:
            self.mqtt.reply(name, doc)

    def _spawn(self, name: str, cid: str | None, coro: Any) -> None:
        async def run() -> None:
            try:
                detail = await coro
            except asyncio.CancelledError:
                self._reply(name, reply(name, "failed", cid, "cancelled"))
                raise
            except Exception as exc:
                log.exception("command %s failed", name)
                self._reply(name, reply(name, "failed", cid, f"{type(exc).__name__}: {exc}"))
                return
            if isinstance(detail, dict) and detail.get("ok") is False:
                self._reply(name, reply(name, "failed", cid, detail.get("reason"), detail))
            else:
                self._reply(name, reply(name, "done", cid,
                                        detail=detail if isinstance(detail, dict) else None))

        task = asyncio.create_task(run(), name=f"cmd-{name}")
        self._spawned.add(task)
        task.add_done_callback(self._spawned.discard)

    def _commanded(self, action: Callable[[int], Any]) -> Any:
        """Start a commanded action for today now; the coroutine awaiting its end."""
        day = self.schedule.day_of(self.clock.now())
        return self._await_action(self._begin(action(day)))

    def _plant_ids(self) -> set[str]:
        return {p.id for p in self.placement.plants}

    @property
    def busy(self) -> bool:
        """Whether an action (or the clean-up of a cancelled one) is still running."""
        return self._action is not None and not self._action.done()

    # -- pause, resume, e-stop, unlock -----------------------------------------------------

    def pause(self) -> None:
        """Pause: the move of a cut in progress is aborted (`@`), the sequence makes itself
        safe (blade off, tool up) and the cut is done again on resume (a cut between two
        moves finishes first); a dose in progress is finished (a partial dose cannot be
        topped up exactly);
        the action then waits for resume."""
        was = self.machine.state
        self._resume.clear()
        self.machine.to(AppState.PAUSED, "pause command")
        if was == AppState.PRUNING and self._step is not None and not self._step.done():
            self.machinery.abort_motion()

    def resume(self) -> None:
        """Carry on where the pause stopped."""
        back = self.machine.paused_from or AppState.IDLE
        self.machine.to(back, "resume command")
        self._resume.set()

    def estop(self, reason: str) -> None:
        """E-stop now (the driver's `E`, GPIO safe), from any state; cancel the action."""
        self.machinery.emergency_stop()
        self._enter_estop(reason)

    def _enter_estop(self, reason: str) -> None:
        self._resume.set()
        if self.machine.state not in (AppState.STOPPING, AppState.NOT_COMMISSIONED):
            self.machine.to(AppState.ESTOPPED, reason)
        self._cancel_action()

    def _cancel_action(self) -> None:
        if self._action is not None and not self._action.done():
            self._action.cancel()

    async def unlock(self) -> dict[str, Any]:
        """Clear the e-stop (F09) or a fault; idle again."""
        await self.machinery.unlock()
        self.machine.to(AppState.IDLE, "unlock command")
        return {"ok": True}

    async def _checkpoint(self) -> None:
        """Wait while paused (an e-stop cancels the action, waiting or not)."""
        await self._resume.wait()

    # -- actions ---------------------------------------------------------------------------

    def _begin(self, coro: Any) -> asyncio.Future[Any]:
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
            self._set_action(None)

    async def _run_action(self, coro: Any) -> Any:
        """Run an action coroutine as the one current action (cancelled by e-stop / stop)."""
        return await self._await_action(self._begin(coro))

    async def _await_action(self, action: asyncio.Future[Any]) -> Any:
        try:
            return await asyncio.shield(action)
        except asyncio.CancelledError:
            if not action.done():
                action.cancel()
            raise

    async def _tool_step(self, coro: Any) -> Any:
        """Run one tool sequence; one that a pause aborted raises Paused (after the sequence
        made itself safe); an e-stop or stop cancels the whole action."""
        self._step = asyncio.ensure_future(coro)
        try:
            return await self._step
        except (SequenceFailed, FarmbotError) as exc:
            if self.machine.state == AppState.PAUSED:
                raise Paused(str(exc)) from exc
            raise
        finally:
            self._step = None

    async def irrigate(self, day: int, plants: list[str] | None = None,
                       dose_ml: float | None = None, *, manual: bool = False) -> dict[str, Any]:
        """Water each plant its dose, one at a time, each journaled before and after."""
        self.machine.to(AppState.IRRIGATING, "manual irrigation" if manual else
                        f"scheduled irrigation of day {day}")
        dose = dose_ml if dose_ml is not None else self.config.schedule.dose_ml
        half = self.config.garden.half
        chosen = [p for p in self.placement.plants if plants is None or p.id in plants]
        action = "irrigate-manual" if manual else "irrigate"
        stamp = self.clock.now().strftime("%H%M%S") if manual else None
        centres = [p.seed_cm for p in chosen]
        order = [chosen[i] for i in short_path((0.0, 0.0), centres)]
        given, skipped, failed = [], [], []
        for plant in order:
            name = f"{action}@{stamp}" if stamp else action
            key = action_key(self.cycle, day, plant.id, name)
            status = await self._j(self.journal.plan,
                                   key, self.cycle, day, plant.id, name, {"dose_ml": dose})
            if status in ("done", "interrupted"):
                skipped.append(plant.id)
                continue
            while True:
                await self._checkpoint()
                self._set_action("irrigating", plant.id)
                await self._j(self.journal.start, key)
                try:
                    record = await self._tool_step(self.machinery.irrigate(
                        {plant.id: plant.seed_cm}, dose, half=half))
                except Paused:
                    await self._j(self.journal.finish, key, "cancelled", error="paused")
                    continue
                except asyncio.CancelledError:
                    await self._j(self.journal.finish,
                                  key, "cancelled", error=self._why_cancelled())
                    raise
                except (SequenceFailed, ToolError, FarmbotError) as exc:
                    result = exc.record.to_dict() if isinstance(exc, SequenceFailed) else None
                    await self._j(self.journal.finish, key, "failed", result, str(exc))
                    self._error("irrigation", f"{plant.id}: {exc}", day)
                    failed.append(plant.id)
                    break
                ml = sum(d.dose_ml for d in record.doses)
                await self._j(self.journal.finish, key, "done", record.to_dict())
                await self._j(self.journal.save_dose, key, self.cycle, day, plant.id, ml)
                self._event("irrigated", day=day, plant=plant.id, dose_ml=ml, key=key)
                given.append(plant.id)
                break
        return {"ok": not failed, "day": day, "watered": given, "skipped": skipped,
                "failed": failed, "dose_ml": dose,
                **({"reason": f"irrigation failed for {failed}"} if failed else {})}

    async def _capture_action(self, day: int) -> dict[str, Any]:
        self.machine.to(AppState.SENSING, "capture")
        capture = await self.capture(day)
        return {"ok": capture is not None, "day": day,
                **({} if capture else {"reason": self.status.last_error})}

    async def capture(self, day: int) -> Capture | None:
        """One overhead capture, archived and journaled; None (reason recorded and published)
        when the camera gives no fresh, valid image."""
        self._set_action("capturing")
        if self.twin is not None:
            await self.worker.run("twin growth", self.twin.advance_to, day)
        try:
            capture = await self.camera.capture()
        except CameraError as exc:
            self._last_capture = None
            await self._j(self.journal.record_image, self.cycle, day, None, "refused", str(exc))
            self._error("camera", str(exc), day)
            return None
        path = await self.worker.run("archive", self._archive, capture, day)
        await self._j(self.journal.record_image, self.cycle, day, str(path), "ok", None,
                                  capture.taken_at.isoformat())
        if self.config.camera.calibration is not None:
            capture = await self.worker.run("rectify", self._rectified, capture)
        self._last_capture = (day, self.clock.now(), capture)
        self._event("captured", day=day, path=str(path))
        return capture

    def _rectified(self, capture: Capture) -> Capture:
        """The capture warped into the bed half's frame at camera.px_per_cm (the archive
        keeps the camera's own image)."""
        calibration = self.config.camera.calibration
        assert calibration is not None
        half = self.config.tools.halves[self.config.garden.half]
        bed = self.placement.bed
        image = rectify(capture.image_bgr, calibration.fitted(),
                        (half.origin_x_mm, half.origin_y_mm), (bed.width_cm, bed.height_cm),
                        self.config.camera.px_per_cm)
        return dataclasses.replace(capture, image_bgr=image, encoded=None, truth_labels=None)

    def _archive(self, capture: Capture, day: int) -> Path:
        folder = self.config.data_path(self.config.camera.archive_dir) / \
            f"c{self.cycle}" / f"d{day:03d}"
        folder.mkdir(parents=True, exist_ok=True)
        local = self.clock.now().astimezone(self.schedule.tz)
        path = folder / f"{local:%H%M%S}{capture.suffix}"
        if capture.encoded is not None:
            tmp = path.with_suffix(path.suffix + ".part")
            tmp.write_bytes(capture.encoded)
            tmp.replace(path)
        return path

    async def estimate(self, day: int) -> GardenState | None:
        """The day's state from a fresh capture (the hour's, if just taken); None with the
        reason recorded and published when the image or the estimation fails."""
        self.machine.to(AppState.SENSING, f"state estimation of day {day}")
        capture = None
        if self._last_capture is not None:
            cday, at, cap = self._last_capture
            if cday == day and (self.clock.now() - at).total_seconds() <= CAPTURE_REUSE_S:
                capture = cap
        if capture is None:
            capture = await self.capture(day)
        if capture is None:
            self._event("estimation failed", day=day, reason=self.status.last_error)
            return None
        self._set_action("estimating")
        try:
            estimate = await self.worker.run("state estimation", self.estimator.estimate,
                                             capture, day)
        except (EstimationError, ValueError) as exc:
            self._error("estimation", str(exc), day)
            self._event("estimation failed", day=day, reason=str(exc))
            return None
        await self._j(self.journal.save_state, self.cycle, day, estimate.state.to_dict(),
                                self.config.perception.segmentation)
        await self._j(self.journal.save_track, self.cycle, day, estimate.tracker_output)
        metrics = {"coverage": round(float(estimate.metrics.coverage), 4),
                   "diversity": round(float(estimate.metrics.diversity), 4)}
        normalised = {t: round(float(v), 4) for t, v in estimate.metrics.normalised.items()}
        self.status.last_metrics = {"day": day, **metrics}
        if estimate.labels is not None:
            bed = self.placement.bed
            h, w = capture.image_bgr.shape[:2]
            self._sensing = Sensing(day, capture.image_bgr, estimate.labels,
                                    (w / bed.width_cm, h / bed.height_cm))
        self._event("state estimated", day=day, **metrics, normalised=normalised)
        return estimate.state

    async def _state_of(self, day: int) -> GardenState | None:
        found = await self._j(self.journal.latest_state, self.cycle)
        if found is None or found[0] != day:
            return None
        return GardenState.from_dict(found[1])

    async def prune_session(self, day: int, *, plant: str | None = None,
                            rate: float | None = None, tool: str | None = None,
                            manual: bool = False) -> dict[str, Any]:
        """Sensing (the day's state, estimated now if missing), planning, then each cut:
        choose point, move, measure, cut, verify. Finished cuts are never repeated."""
        tool = tool or self.config.garden.tool
        action = "prune-manual" if manual else "prune"
        planned = [] if manual else await self._planned(day, action)
        if not planned:
            state = await self._state_of(day)
            if state is None:
                state = await self.estimate(day)
            if state is None:
                return {"ok": False, "day": day, "reason": f"no state for day {day}: "
                        f"{self.status.last_error}"}
            self.machine.to(AppState.PLANNING, f"planning the prunes of day {day}")
            self._set_action("planning")
            history = await self._history(day)
            if plant is not None:
                one = await self.worker.run(
                    "planning", functools.partial(
                        plan_one, state, plant, rate or 0.15, "prune command", history=history,
                        sensing=self._sensing, model=self.prune_model))
                planned = [one] if one else []
            else:
                planned = await self.worker.run(
                    "planning", functools.partial(
                        plan_session, state, self.config.garden.policy, self.params, day,
                        history=history, sensing=self._sensing, model=self.prune_model,
                        cut=cut_effect(tool)))
            stamp = self.clock.now().strftime("%H%M%S") if manual else None
            name = f"{action}@{stamp}" if stamp else action
            for cut in planned:
                await self._j(self.journal.plan,
                              action_key(self.cycle, day, cut.plant, name), self.cycle, day,
                                  cut.plant, name, {**cut.to_dict(), "tool": tool})
            self._event("prunes planned", day=day, plants=[c.plant for c in planned])
            keys = [action_key(self.cycle, day, c.plant, name) for c in planned]
        else:
            keys = [action_key(self.cycle, day, c.plant, action) for c in planned]
        self.machine.to(AppState.PRUNING, f"pruning {len(planned)} plants on day {day}")
        done, failed, skipped, not_cut = [], [], [], []
        for cut, key in zip(planned, keys, strict=True):
            if await self._j(self.journal.is_done, key):
                skipped.append(cut.plant)
                continue
            outcome = await self._prune_one(day, cut, key, tool)
            {"done": done, "failed": failed, "not cut": not_cut}[outcome].append(cut.plant)
        self._event("prune session", day=day, pruned=done, failed=failed, skipped=skipped,
                    not_cut=not_cut)
        return {"ok": not failed, "day": day, "pruned": done, "failed": failed,
                "skipped": skipped, "not_cut": not_cut,
                **({"reason": f"cuts failed: {failed}"} if failed else {})}

    async def _history(self, day: int) -> list[GardenState]:
        """The journaled states of the days before `day` (the last history_days)."""
        rows = await self._j(self.journal.rows, "states", self.cycle)
        earlier = sorted((r for r in rows if r["day"] < day), key=lambda r: r["day"])
        keep = earlier[-self.config.perception.history_days:]
        return [GardenState.from_dict(json.loads(r["state"])) for r in keep]

    async def _planned(self, day: int, action: str) -> list[PlannedPrune]:
        rows = [r for r in await self._j(self.journal.actions, self.cycle, day, action) if r.plan]
        return [PlannedPrune.from_dict(r.plan) for r in rows if r.plan is not None]

    async def _prune_one(self, day: int, cut: PlannedPrune, key: str, tool: str) -> str:
        """One planned cut: servo, cut, verify. "done", "failed" or "not cut" (servoing
        failed and the configuration or the operator said skip)."""
        half = self.config.garden.half
        while True:
            await self._checkpoint()
            self._set_action("pruning", cut.plant)
            await self._j(self.journal.start, key)
            try:
                point_cm, servo = await self._servo(day, cut)
                if point_cm is None:
                    reason = f"not cut: {servo.get('decision')}"
                    await self._j(self.journal.finish, key, "skipped", {"servo": servo}, reason)
                    self._event("prune skipped", day=day, plant=cut.plant, key=key,
                                reason=reason, servo_reason=servo.get("reason"))
                    return "not cut"
                before = await self._look_at(point_cm, reuse=True)
                record = await self._tool_step(self.machinery.prune(
                    cut.center_cm, point_cm, tool, half=half))
                verdict = await self._verify_cut(point_cm, before)
            except Paused:
                await self._j(self.journal.finish,
                              key, "cancelled", error="paused: the step was aborted")
                self._event("prune paused", day=day, plant=cut.plant, key=key)
                continue
            except asyncio.CancelledError:
                await self._j(self.journal.finish, key, "cancelled", error=self._why_cancelled())
                raise
            except (SequenceFailed, ToolError, FarmbotError) as exc:
                result = exc.record.to_dict() if isinstance(exc, SequenceFailed) else None
                await self._j(self.journal.finish, key, "failed", result, str(exc))
                if result is not None:
                    await self._j(self.journal.save_prune,
                                  key, self.cycle, day, cut.plant, "failed", result)
                self._error("prune", f"{cut.plant}: {exc}", day)
                return "failed"
            verified = record.outcome == "done" and any(
                s.name == "lower" and s.ok for s in record.steps)
            doc = {**record.to_dict(), "servo": servo, "cut_check": verdict}
            if not verified:
                await self._j(self.journal.finish,
                              key, "failed", doc, "the cut could not be verified")
                await self._j(self.journal.save_prune,
                              key, self.cycle, day, cut.plant, "unverified", doc)
                self._error("prune", f"{cut.plant}: the cut could not be verified", day)
                return "failed"
            await self._j(self.journal.finish, key, "done", doc)
            await self._j(self.journal.save_prune, key, self.cycle, day, cut.plant, "done", doc)
            self._event("pruned", day=day, plant=cut.plant, key=key, tool=tool,
                        point_cm=list(point_cm), rate=cut.rate,
                        servo_error_cm=servo.get("error_cm"),
                        leaf_gone=verdict.get("leaf_gone") if verdict else None,
                        depth_cm=record.depth_cm, duration_s=round(record.duration_s, 3))
            return "done"

    async def _look_at(self, point_cm: tuple[float, float], *,
                       reuse: bool = False) -> np.ndarray | None:
        """An on-board image with the head over `point_cm` (for verifying the cut); None
        without an on-board camera, with verification off, or when the camera fails.
        `reuse`: servoing's last image when it was taken over this point."""
        if not self.config.perception.verify_cuts or self.onboard is None:
            return None
        seen, self._onboard_seen = self._onboard_seen, None
        if reuse and seen is not None and math.dist(seen[0], point_cm) < 1e-6:
            return seen[1]
        await self._tool_step(self.machinery.travel_over(point_cm,
                                                         half=self.config.garden.half))
        try:
            return (await self.onboard.capture()).image_bgr
        except CameraError as exc:
            log.warning("on-board camera for the cut check: %s", exc)
            return None

    async def _verify_cut(self, point_cm: tuple[float, float], before: np.ndarray | None
                          ) -> dict[str, Any] | None:
        """Compare the leaf's region (a centred square a third of the image high) before and
        after the cut (seed paper VI-B): whether the leaf is gone, and the images' NCC."""
        if before is None:
            return None
        after = await self._look_at(point_cm)
        if after is None or after.shape != before.shape:
            return {"checked": False, "reason": "no comparable on-board image after the cut"}
        h, w = before.shape[:2]
        half = h // 6
        region = (slice(h // 2 - half, h // 2 + half), slice(w // 2 - half, w // 2 + half))
        check = check_cut(before[region], after[region])
        return {"checked": True, "leaf_gone": check.leaf_gone, "ncc": round(check.ncc, 4)}

    async def _servo(self, day: int, cut: PlannedPrune
                     ) -> tuple[tuple[float, float] | None, dict[str, Any]]:
        """Visual servoing (seed paper VI-B): bring the on-board camera over the planned
        point by NCC against the day's overhead image. The point to cut at (the converged
        command; on failure what `perception.servo_failure` says: None to skip, the
        operator's correction, or the planned point) and what happened."""
        if self.onboard is None or self.onboard_model is None:
            return cut.point_cm, {"used": False, "reason": "servoing is off"}
        sensing = self._sensing
        if sensing is None or sensing.day != day:
            return cut.point_cm, {"used": False, "reason": "no overhead image of the day"}
        half = self.config.garden.half
        self._set_action("servoing", cut.plant)
        if self._localiser is None or self._localiser[0] is not sensing:
            self._localiser = (sensing, await self.worker.run(
                "localiser", Localiser, sensing.image_bgr, sensing.px_per_cm,
                self.onboard_model))
        localiser = self._localiser[1]
        head: list[tuple[float, float]] = []

        async def move(point_cm: tuple[float, float]) -> None:
            await self.machinery.travel_over(point_cm, half=half)
            head[:] = [point_cm]

        async def look() -> Any:
            image = (await self.onboard.capture()).image_bgr  # type: ignore[union-attr]
            self._onboard_seen = (head[0], image) if head else None
            return image

        try:
            result = await self._tool_step(servo_to(cut.point_cm, cut.point_cm, move, look,
                                                    localiser.localise))
            detail: dict[str, Any] = {"used": True, **result.to_dict()}
        except CameraError as exc:
            self._error("servo", f"{cut.plant}: on-board camera: {exc}", day)
            result, detail = None, {"used": True, "converged": False, "reason": str(exc)}
        if result is not None and result.converged:
            commanded = (float(result.commanded_cm[0]), float(result.commanded_cm[1]))
            if math.dist(commanded, cut.center_cm) > 0.1:
                return commanded, detail
            detail["reason"] = "converged onto the plant's centre: no direction to cut"
        policy = self.config.perception.servo_failure
        self._event("servo failed", day=day, plant=cut.plant, reason=detail["reason"],
                    then=policy)
        if policy == "planned":
            detail["decision"] = "cut at the planned point"
            return cut.point_cm, detail
        if policy == "operator":
            corrected = await self._wait_for_operator(day, cut, str(detail["reason"]))
            detail["decision"] = (f"operator: cut at {list(corrected)}" if corrected
                                  else "operator: skip")
            return corrected, detail
        detail["decision"] = "skip (servo_failure = skip)"
        return None, detail

    async def _wait_for_operator(self, day: int, cut: PlannedPrune, reason: str
                                 ) -> tuple[float, float] | None:
        """Publish the failed cut and wait for `cmd/correct` (a point, or skip) up to
        `perception.operator_timeout_s`; None is skip (the answer or the timeout)."""
        timeout_s = self.config.perception.operator_timeout_s
        future: asyncio.Future[tuple[float, float] | None] = \
            asyncio.get_running_loop().create_future()
        self._corrections[cut.plant] = future
        self._set_action("waiting for an operator", cut.plant)
        self._event("operator needed", day=day, plant=cut.plant, reason=reason,
                    planned_point_cm=list(cut.point_cm), center_cm=list(cut.center_cm),
                    timeout_s=timeout_s,
                    answer=f"cmd/correct {{\"plant\": \"{cut.plant}\", \"point_cm\": [x, y]}}"
                           " or {\"skip\": true}")
        # the timeout runs on the garden's clock (wall or simulated), like the schedule
        deadline = asyncio.ensure_future(self.clock.sleep_until(
            self.clock.now() + dt.timedelta(seconds=timeout_s)))
        try:
            await asyncio.wait({future, deadline}, return_when=asyncio.FIRST_COMPLETED)
            if future.done():
                return future.result()
            self._event("operator timeout", day=day, plant=cut.plant, timeout_s=timeout_s)
            return None
        finally:
            deadline.cancel()
            self._corrections.pop(cut.plant, None)
            if not future.done():
                future.cancel()

    def _why_cancelled(self) -> str:
        state = self.machine.state
        return {AppState.ESTOPPED: "e-stopped", AppState.STOPPING: "service stopping",
                AppState.FAULT: "fault"}.get(state, "cancelled")

    # -- the schedule ----------------------------------------------------------------------

    def _record_missed(self, now: dt.datetime) -> None:
        """Every past task of the cycle never run (the Pi was off) is recorded as missed."""
        start = self.schedule.local(0, dt.time(0, 0)) - dt.timedelta(seconds=1)
        for task in self.schedule.between(start, now):
            if task.kind == "capture" or not self.schedule.is_late(task, now):
                continue
            if self.journal.task_status(self.cycle, task.key) is None:
                self._missed(task, "the service was not running")

    def _missed(self, task: Occurrence, reason: str) -> None:
        log.warning("task %s missed: %s", task.key, reason)
        self._j_soon(self.journal.set_task, self.cycle, task.key, task.day, task.kind, task.at,
                     "missed", reason)
        self._event("missed", task=task.key, day=task.day, kind=task.kind, reason=reason)

    async def _scheduler(self) -> None:
        cursor = self.clock.now()
        # tasks of the grace period before the start (a restart after a short outage) run
        # now; a past hourly capture does not (the next one comes within the hour)
        grace = dt.timedelta(minutes=self.config.schedule.grace_min)
        backlog = [t for t in self.schedule.between(cursor - grace, cursor)
                   if t.kind != "capture"
                   and await self._j(self.journal.task_status,
                                     self.cycle, t.key) not in ("done", "missed")]
        for task in sorted(backlog):
            await self._run_task(task)
        while True:
            nxt = self.schedule.next_after(cursor)
            if nxt is None:
                log.info("the cycle is over: no more scheduled tasks")
                self._event("cycle over", day=self.schedule.day_of(cursor))
                return
            await self.clock.sleep_until(nxt.at)
            now = self.clock.now()
            due = self.schedule.between(cursor, now)
            cursor = now
            captures = [t for t in due if t.kind == "capture"]
            for task in due:
                if task.kind == "capture" and task is not captures[-1]:
                    continue  # only the newest hourly capture of a backlog
                await self._run_task(task)

    async def _run_task(self, task: Occurrence) -> None:
        if await self._j(self.journal.task_status, self.cycle, task.key) in ("done", "missed"):
            return
        while True:
            now = self.clock.now()
            if self.schedule.is_late(task, now):
                self._missed(task, f"not run in time (state {self.machine.state})")
                return
            if self.machine.state == AppState.IDLE and (self._action is None
                                                        or self._action.done()):
                break
            # busy (a commanded action, paused, e-stopped): wait for the next transition
            # (real seconds, whatever the clock), then look at the time again
            self._transitioned.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._transitioned.wait(), 1.0)
        await self._j(self.journal.set_task,
                      self.cycle, task.key, task.day, task.kind, task.at, "running")
        try:
            if task.kind == "irrigate":
                result = await self._run_action(self.irrigate(task.day))
                ok, reason = result["ok"], result.get("reason")
            elif task.kind == "capture":
                result = await self._run_action(self._capture_action(task.day))
                ok, reason = result["ok"], result.get("reason")
            elif task.kind == "estimate":
                state = await self._run_action(self._estimate_action(task.day))
                ok, reason = state is not None, None if state else self.status.last_error
            else:
                result = await self._run_action(self.prune_session(task.day))
                ok, reason = result["ok"], result.get("reason")
        except asyncio.CancelledError:
            if self.machine.state == AppState.STOPPING:
                raise
            await self._j(self.journal.set_task,
                          self.cycle, task.key, task.day, task.kind, task.at, "failed",
                                  self._why_cancelled())
            return
        except Exception as exc:
            log.exception("task %s failed", task.key)
            self._error("schedule", f"{task.key}: {type(exc).__name__}: {exc}", task.day)
            await self._j(self.journal.set_task,
                          self.cycle, task.key, task.day, task.kind, task.at, "failed",
                                  str(exc))
            return
        await self._j(self.journal.set_task, self.cycle, task.key, task.day, task.kind, task.at,
                              "done" if ok else "failed", reason)
        if task.kind == "prune" or (task.kind == "estimate"
                                    and not self.schedule.is_prune_day(task.day)):
            await self._day_summary(task.day)

    async def _estimate_action(self, day: int) -> GardenState | None:
        return await self.estimate(day)

    async def _day_summary(self, day: int) -> None:
        doses = [r for r in await self._j(self.journal.rows, "doses", self.cycle, day)]
        prunes = [r for r in await self._j(self.journal.rows, "prunes", self.cycle, day)]
        tasks = {r["key"]: r["status"] for r in await self._j(self.journal.rows,
                                                              "tasks", self.cycle)
                 if r["day"] == day}
        self._event("day summary", day=day, date=self.schedule.date_of(day).isoformat(),
                    water_ml=sum(r["dose_ml"] for r in doses),
                    prunes=sum(1 for r in prunes if r["outcome"] == "done"),
                    metrics=self.status.last_metrics, tasks=tasks)

    def _restore_tracker(self) -> None:
        found = self.journal.latest_state(self.cycle)
        if found is None:
            return
        try:
            self.estimator.restore(GardenState.from_dict(found[1]))
            log.info("tracking continues from the journaled state of day %d", found[0])
        except Exception as exc:
            self._error("journal", f"cannot restore the state of day {found[0]}: {exc}")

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
                    self._error("worker", message)
                self.healthy = False
            else:
                self._stuck_reported = False
                self.healthy = True
            if lag_s > max(1.0, 5 * tick_s):
                log.warning("the event loop was blocked for %.1f s", lag_s)
            if self.healthy:
                self.notify("WATCHDOG=1")

