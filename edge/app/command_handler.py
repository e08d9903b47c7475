"""MQTT commands to the garden: parse and validate, refuse with the reason, or dispatch to
the service, and reply on `cmd/<name>/result` (accepted, then done or failed).

A prune or irrigate command sent with `confirm: true` (what Home Assistant's session
buttons send) starts nothing: it is answered `waiting` and waits CONFIRM_WINDOW_S for
`cmd/confirm`, which starts it as if it came then. A newer one replaces it; an e-stop, a
pause or the window's end drop it."""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any, Protocol

from drivers.tools.errors import ToolConfigError
from edge.app.commands import (
    CONFIRM_WINDOW_S,
    MAX_NAME_CHARS,
    CommandError,
    CorrectCommand,
    IrrigateCommand,
    PruneCommand,
    ToolCommand,
    _Command,
    parse_command,
    reply,
    shorten,
)
from edge.app.machine import Machine
from edge.app.operator import OperatorDesk

log = logging.getLogger(__name__)
Action = Callable[[int], Awaitable[Any]]
RETAINED = ("a retained command is not acted on (the broker keeps it and gives it again at "
            "every connection): publish it without retain; clear it with an empty retained "
            "message")
RETAINED_ESTOP = ("e-stopped: this e-stop was a retained message, which stops the machine at "
                  "every connection until it is cleared (an empty retained message)")
CLEARED = ("an empty retained message (what clearing a retained command sends) is not a "
           "command: nothing done")
CLEARED_ESTOP = ("e-stopped: an empty retained e-stop (what clearing a retained one sends) "
                 "stops all the same; unlock when ready")


class CommandTarget(Protocol):
    """What the commands act on (GardenApp)."""

    machine: Machine
    operator: OperatorDesk

    @property
    def busy(self) -> bool: ...

    @property
    def action_name(self) -> str | None: ...

    def plant_ids(self) -> set[str]: ...

    def estop(self, reason: str) -> None: ...

    def pause(self) -> None: ...

    def resume(self) -> None: ...

    async def unlock(self) -> dict[str, Any]: ...

    def commanded(self, action: Action) -> Awaitable[Any]: ...

    async def capture_action(self, day: int) -> dict[str, Any]: ...

    async def irrigate(self, day: int, plants: list[str] | None = None,
                       dose_ml: float | None = None, *, manual: bool = False
                       ) -> dict[str, Any]: ...

    async def prune_session(self, day: int, *, plant: str | None = None,
                            rate: float | None = None, tool: str | None = None,
                            manual: bool = False) -> dict[str, Any]: ...

    async def name_tool(self, mounted: str | None) -> dict[str, Any]: ...


class CommandHandler:
    """Handles each command `name` with its raw `payload` (in the loop); `send(name, doc)`
    publishes a reply."""

    def __init__(self, target: CommandTarget, send: Callable[[str, dict[str, Any]], None],
                 *, awaiting: Callable[[dict[str, Any] | None], None] | None = None,
                 confirm_window_s: float = CONFIRM_WINDOW_S) -> None:
        self.target = target
        self.send = send
        # told {"command", "until"} while a session command waits for cmd/confirm, then None
        self.awaiting = awaiting
        self.confirm_window_s = confirm_window_s
        self._pending: tuple[str, _Command, float] | None = None
        self._pending_timer: asyncio.TimerHandle | None = None
        self._spawned: set[asyncio.Task[Any]] = set()

    def _set_pending(self, name: str | None, command: _Command | None = None) -> None:
        """A session command waiting for cmd/confirm (None: nothing waits)."""
        if self._pending_timer is not None:
            self._pending_timer.cancel()
            self._pending_timer = None
        if name is None or command is None:
            had, self._pending = self._pending is not None, None
            if had and self.awaiting is not None:
                self.awaiting(None)
            return
        self._pending = (name, command, time.monotonic() + self.confirm_window_s)
        with contextlib.suppress(RuntimeError):  # outside a loop: expires when next asked
            self._pending_timer = asyncio.get_running_loop().call_later(
                self.confirm_window_s, self._set_pending, None)
        if self.awaiting is not None:
            until = dt.datetime.now(dt.UTC) + dt.timedelta(seconds=self.confirm_window_s)
            self.awaiting({"command": name, "until": until.isoformat(timespec="seconds")})

    def _take_pending(self) -> tuple[str, _Command] | None:
        pending = self._pending
        self._set_pending(None)
        if pending is None or time.monotonic() > pending[2]:
            return None
        return pending[0], pending[1].model_copy(update={"confirm": False})

    def handle(self, name: str, payload: bytes, retained: bool = False) -> None:
        """One command: validate, refuse with a reason, or act. A retained command (the
        broker's copy of an old one, given at every subscription) is refused; a retained
        e-stop still stops the machine (and says how to clear it). Every command gets a
        reply, even one that trips over a bug here (an error reply, the traceback logged)."""
        try:
            self._handle(name, payload, retained)
        except Exception as exc:  # (an e-stop that raises is answered in _handle)
            log.exception("command %s: unexpected error (payload %r)",
                          shorten(name, MAX_NAME_CHARS), payload[:200])
            self.send(name, reply(name, "done" if name == "estop" else "error",
                                  reason=f"{'e-stopped; ' if name == 'estop' else ''}"
                                         f"internal error: {type(exc).__name__}"))

    def _handle(self, name: str, payload: bytes, retained: bool) -> None:
        target = self.target
        cleared = retained and not payload.strip()
        if name == "estop":  # first, before parsing anything: the E goes out now
            self._set_pending(None)
            try:
                target.estop("estop command")
            except Exception as exc:
                log.exception("the e-stop command failed")
                self.send(name, reply(name, "failed",
                                      reason=f"the e-stop failed: {type(exc).__name__}: {exc}"))
                return
            if retained:
                self.send(name, reply(name, "done",
                                      reason=CLEARED_ESTOP if cleared else RETAINED_ESTOP))
                return
        if retained:
            self.send(name, reply(name, "refused", reason=CLEARED if cleared else RETAINED))
            return
        try:
            command = parse_command(name, payload)
        except CommandError as exc:
            log.warning("malformed command %s: %s (payload %r)", shorten(name, MAX_NAME_CHARS),
                        exc, payload[:200])
            if name == "estop":  # stopped all the same: say so, and what was wrong
                self.send(name, reply(name, "done", reason=f"e-stopped; payload ignored: "
                                                           f"{exc}"))
                return
            self.send(name, reply(name, "error", reason=str(exc)))
            return
        cid = command.id
        if name == "estop":
            self.send(name, reply(name, "done", cid))
            return
        if name == "correct":
            assert isinstance(command, CorrectCommand)
            self.send(name, target.operator.correct(command))
            return
        if name == "confirm":
            pending = self._take_pending()
            if pending is None:
                self.send(name, reply(name, "refused", cid, "nothing waits for a "
                                      "confirmation (or it waited longer than "
                                      f"{self.confirm_window_s:g} s)"))
                return
            self.send(name, reply(name, "done", cid, detail={"confirmed": pending[0]}))
            name, command = pending
            cid = command.id
        elif name == "pause":
            self._set_pending(None)
        refusal = target.machine.refusal(name)
        if refusal is None and name in ("prune", "irrigate", "capture", "tool") and target.busy:
            refusal = f"cannot trigger {name}: {target.action_name or 'an action'} is " \
                      "still running; wait until idle"
        if refusal is not None:
            log.info("command %s refused: %s", name, refusal)
            self.send(name, reply(name, "refused", cid, refusal))
            return
        if name == "pause":
            target.pause()
            self.send(name, reply(name, "done", cid))
        elif name == "resume":
            target.resume()
            self.send(name, reply(name, "done", cid))
        elif name == "unlock":
            self.send(name, reply(name, "accepted", cid))
            self.spawn(name, cid, target.unlock())
        elif name == "capture":
            self.send(name, reply(name, "accepted", cid))
            self.spawn(name, cid, target.commanded(target.capture_action))
        elif name == "tool":
            assert isinstance(command, ToolCommand)
            self.send(name, reply(name, "accepted", cid))
            self.spawn(name, cid, target.name_tool(command.mounted))
        elif name == "irrigate":
            assert isinstance(command, IrrigateCommand)
            unknown = [p for p in command.plants or [] if p not in target.plant_ids()]
            if unknown:
                self.send(name, reply(name, "error", cid, f"unknown plants: {unknown}"))
                return
            if self._waits(name, command):
                return
            self.send(name, reply(name, "accepted", cid))
            self.spawn(name, cid, target.commanded(
                lambda day: target.irrigate(day, command.plants, command.dose_ml,
                                            manual=True)))
        elif name == "prune":
            assert isinstance(command, PruneCommand)
            if command.plant is not None and command.plant not in target.plant_ids():
                self.send(name, reply(name, "error", cid,
                                      f"unknown plant {command.plant!r}"))
                return
            if self._waits(name, command):
                return
            self.send(name, reply(name, "accepted", cid))
            self.spawn(name, cid, target.commanded(
                lambda day: target.prune_session(day, plant=command.plant, rate=command.rate,
                                                 tool=command.tool, manual=True)))

    def _waits(self, name: str, command: PruneCommand | IrrigateCommand) -> bool:
        """Whether `command` asks for a confirmation first (then it waits, answered)."""
        if not command.confirm:
            return False
        self._set_pending(name, command)
        what = "the prune session" if name == "prune" else "the watering"
        self.send(name, reply(name, "waiting", command.id,
                              f"confirm to start {what}: cmd/confirm (Home Assistant: "
                              f"Confirm) within {self.confirm_window_s:g} s"))
        return True

    def spawn(self, name: str, cid: str | None, awaitable: Awaitable[Any]) -> None:
        """Run an accepted command's work; reply done (with its detail) or failed."""
        async def run() -> None:
            try:
                detail = await awaitable
            except asyncio.CancelledError:
                self.send(name, reply(name, "failed", cid, "cancelled"))
                raise
            except ToolConfigError as exc:  # the operator named a tool the rack lacks
                log.warning("command %s failed: %s", name, exc)
                self.send(name, reply(name, "failed", cid, f"{type(exc).__name__}: {exc}"))
                return
            except Exception as exc:
                log.exception("command %s failed", name)
                self.send(name, reply(name, "failed", cid, f"{type(exc).__name__}: {exc}"))
                return
            if isinstance(detail, dict) and detail.get("ok") is False:
                self.send(name, reply(name, "failed", cid, detail.get("reason"), detail))
            else:
                self.send(name, reply(name, "done", cid,
                                      detail=detail if isinstance(detail, dict) else None))

        task = asyncio.create_task(run(), name=f"cmd-{name}")
        self._spawned.add(task)
        task.add_done_callback(self._spawned.discard)
