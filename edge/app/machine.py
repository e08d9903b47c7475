"""The application's explicit states, the legal transitions, and which command each allows.

    starting -> idle                         hardware up
    starting -> not-commissioned             a real machine whose measurements are missing:
                                             nothing moves; only a stop leaves it
    idle -> irrigating | sensing | pruning   scheduled or commanded work
    sensing -> planning -> pruning -> idle   a prune session (planning: policy + points)
    irrigating | sensing | planning | pruning -> paused -> (back where it was: the phase the
                                             action reached while paused)
    any -> e-stopped                         the e-stop (only `unlock` leaves it: -> idle)
    any -> fault                             an unrecoverable error (only `unlock` leaves it)

`Machine.refusal(command)` gives the reason a command is refused now, or None.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Callable

log = logging.getLogger(__name__)


class AppState(enum.StrEnum):
    """The service's state (published in `.../state`)."""

    STARTING = "starting"
    NOT_COMMISSIONED = "not-commissioned"
    IDLE = "idle"
    IRRIGATING = "irrigating"
    SENSING = "sensing"
    PLANNING = "planning"
    PRUNING = "pruning"
    PAUSED = "paused"
    ESTOPPED = "e-stopped"
    FAULT = "fault"
    STOPPING = "stopping"


S = AppState
WORKING = frozenset({S.IRRIGATING, S.SENSING, S.PLANNING, S.PRUNING})
TRANSITIONS: dict[AppState, frozenset[AppState]] = {
    S.STARTING: frozenset({S.IDLE, S.NOT_COMMISSIONED, S.FAULT, S.ESTOPPED, S.STOPPING}),
    S.NOT_COMMISSIONED: frozenset({S.STOPPING}),
    S.IDLE: frozenset({S.IRRIGATING, S.SENSING, S.PLANNING, S.PRUNING, S.ESTOPPED, S.FAULT,
                       S.STOPPING}),
    S.IRRIGATING: frozenset({S.IDLE, S.PAUSED, S.ESTOPPED, S.FAULT, S.STOPPING}),
    S.SENSING: frozenset({S.IDLE, S.PLANNING, S.PAUSED, S.ESTOPPED, S.FAULT, S.STOPPING}),
    S.PLANNING: frozenset({S.IDLE, S.PRUNING, S.PAUSED, S.ESTOPPED, S.FAULT, S.STOPPING}),
    S.PRUNING: frozenset({S.IDLE, S.SENSING, S.PAUSED, S.ESTOPPED, S.FAULT, S.STOPPING}),
    S.PAUSED: frozenset({S.IRRIGATING, S.SENSING, S.PLANNING, S.PRUNING, S.IDLE, S.ESTOPPED,
                         S.FAULT, S.STOPPING}),
    S.ESTOPPED: frozenset({S.IDLE, S.FAULT, S.STOPPING}),
    S.FAULT: frozenset({S.IDLE, S.ESTOPPED, S.STOPPING}),
    S.STOPPING: frozenset(),
}
COMMANDS = ("prune", "irrigate", "confirm", "pause", "resume", "estop", "unlock", "capture",
            "tool")


class IllegalTransition(RuntimeError):
    """A transition the table does not allow (a bug in the caller, logged loudly)."""


class Machine:
    """The current state and its history; listeners hear every transition
    (old, new, reason)."""

    def __init__(self) -> None:
        self.state = AppState.STARTING
        self.paused_from: AppState | None = None
        self.missing: list[str] = []  # what a not-commissioned machine still needs measured
        self._resuming = False
        self._listeners: list[Callable[[AppState, AppState, str], None]] = []

    def listen(self, listener: Callable[[AppState, AppState, str], None]) -> None:
        """Call `listener(old, new, reason)` after every transition."""
        self._listeners.append(listener)

    def to(self, new: AppState, reason: str) -> None:
        """Go to `new` (IllegalTransition if the table forbids it; staying is a no-op).

        While paused, an action that moves on to its next phase (sensing -> planning ->
        pruning) does not leave the pause: it becomes where resume goes back to, and the
        action waits at its next checkpoint."""
        old = self.state
        if new == old:
            return
        if old == AppState.PAUSED and new in WORKING and not self._resuming:
            self.paused_from = new
            log.info("paused: %s waits for resume (%s)", new, reason)
            return
        if new not in TRANSITIONS[old]:
            raise IllegalTransition(f"{old} -> {new} is not a legal transition ({reason})")
        if new == AppState.PAUSED:
            self.paused_from = old
        elif old == AppState.PAUSED or new in (AppState.ESTOPPED, AppState.FAULT, AppState.IDLE):
            self.paused_from = None
        self.state = new
        log.info("state %s -> %s: %s", old, new, reason)
        for listener in list(self._listeners):
            try:
                listener(old, new, reason)
            except Exception:
                log.exception("state listener failed")

    def resume(self, reason: str) -> AppState:
        """Leave the pause for where the action is (idle when it ended meanwhile)."""
        back = self.paused_from or AppState.IDLE
        self._resuming = True
        try:
            self.to(back, reason)
        finally:
            self._resuming = False
        return back

    @property
    def working(self) -> bool:
        """Whether an action is running (irrigating, sensing, planning, pruning)."""
        return self.state in WORKING

    def refusal(self, command: str) -> str | None:
        """Why `command` cannot be done now; None when it can."""
        state = self.state
        if command == "estop":
            return None
        if state == AppState.STOPPING:
            return f"cannot {command}: the service is stopping"
        if state == AppState.NOT_COMMISSIONED:
            return (f"cannot {command}: the machine is not commissioned (still to measure: "
                    + "; ".join(self.missing) + ")")
        if command == "unlock":
            if state not in (AppState.ESTOPPED, AppState.FAULT):
                return f"cannot unlock while {state}: nothing to unlock"
            return None
        if state == AppState.ESTOPPED:
            return f"cannot trigger {command} while e-stopped: unlock first"
        if state == AppState.FAULT:
            return f"cannot trigger {command} while in fault: unlock first"
        if state == AppState.STARTING:
            return f"cannot trigger {command} while starting"
        if command == "pause":
            if state == AppState.PAUSED:
                return "cannot pause: already paused"
            if state not in WORKING:
                return f"cannot pause while {state}: nothing is running"
            return None
        if command == "resume":
            return None if state == AppState.PAUSED else f"cannot resume while {state}: " \
                                                         "not paused"
        if state == AppState.PAUSED:
            return f"cannot trigger {command} while paused: resume first"
        if state in WORKING:
            return f"cannot trigger {command} while {state}: wait until idle"
        return None
