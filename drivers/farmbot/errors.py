"""Typed errors of the FarmBot link, and the mapping from the firmware's `R03 V<code>` codes.

Hierarchy::

    FarmbotError
      CommandFailed            the firmware answered a command with an error (has .code)
        EmergencyStopped       R03 V1, or R87 instead of R01 (the firmware is e-stopped)
        FirmwareTimeout        R03 V2 (an axis ran past its timeout; .axis from R71-R73)
        AxisStalled            R03 V3 / V31-V33 (missed steps; .axis is "x", "y", "z" or None)
        CalibrationFailed      R03 V4
        MoveAborted            R03 V5 (the host sent `@`)
        InvalidCommand         R03 V14, or R09 (unknown or unimplemented command)
        NotConfigured          R03 V15, or R88 (CONFIG_OK is 0)
      LinkLost                 no usable link: port gone, not connected, firmware reset
        FirmwareReset          the firmware rebooted (banner or unexpected R88)
        FirmwareUnresponsive   the firmware answers nothing, not even a probe
      ReplyLost                a command's final reply never came and could not be recovered
        MoveUnconfirmed        a move's reply was lost and the position does not confirm it
      EchoMismatch             the firmware read another line than the one sent (R08)
      ZeroNotApplied           an F84 zero did not show in the position within its time
      GaveUp                   a command outlasted its limit; the firmware was e-stopped
      UnsupportedFirmware      the version report is not one this driver speaks
      LimitError               a target outside the gantry's soft limits (nothing was sent)
      PositionUnknown          a move while the position is not established (home first)
      PositionMismatch         a move ended somewhere else than its target
"""

from __future__ import annotations

AXES: tuple[str, str, str] = ("x", "y", "z")


class FarmbotError(Exception):
    """Base of every error raised by drivers.farmbot."""


class CommandFailed(FarmbotError):
    """The firmware reported that a command failed.

    `code` is the firmware's error code (R03 V<code>), `command` the line that was sent.
    """

    def __init__(self, message: str, *, code: int, command: str = "") -> None:
        super().__init__(message)
        self.code = code
        self.command = command


class EmergencyStopped(CommandFailed):
    """The firmware is (or became) emergency-stopped; only F09 (unlock) clears it."""


class FirmwareTimeout(CommandFailed):
    """An axis did not reach its target within its timeout (parameters 11-13)."""

    def __init__(self, message: str, *, code: int, command: str = "", axis: str | None = None):
        super().__init__(message, code=code, command=command)
        self.axis = axis


class AxisStalled(CommandFailed):
    """The encoder saw missed steps beyond the limit on `axis` ("x", "y", "z", None if unknown)."""

    def __init__(self, message: str, *, code: int, command: str = "", axis: str | None = None):
        super().__init__(message, code=code, command=command)
        self.axis = axis


class CalibrationFailed(CommandFailed):
    """Homing or axis-length calibration failed (R03 V4)."""


class MoveAborted(CommandFailed):
    """The move was aborted by `@` (R86, R03 V5)."""


class InvalidCommand(CommandFailed):
    """The firmware did not accept the command (R09, or R03 V14)."""


class NotConfigured(CommandFailed):
    """The firmware refuses movement until `F22 P2 V1` (R88, or R03 V15)."""


class LinkLost(FarmbotError):
    """There is no usable link to the firmware (port missing or closed, reconnecting)."""


class FirmwareReset(LinkLost):
    """The firmware rebooted: its parameters are back to defaults and its position is lost."""


class FirmwareUnresponsive(LinkLost):
    """The firmware answered neither a command nor a probe within the timeout."""


class ReplyLost(FarmbotError):
    """A command's R02/R03 never arrived, and it was not safe to send the command again."""


class MoveUnconfirmed(ReplyLost):
    """A move's final reply was lost and the position reported afterwards is not its target.

    `target_mm` and `position_mm` are (x, y, z) tuples in mm; `position_mm` is None when the
    position could not be read either.
    """

    def __init__(
        self,
        message: str,
        *,
        target_mm: tuple[float, float, float] | None,
        position_mm: tuple[float, float, float] | None,
    ) -> None:
        super().__init__(message)
        self.target_mm = target_mm
        self.position_mm = position_mm


class EchoMismatch(FarmbotError):
    """The firmware's echo (R08) differs from the line sent: it executed something else.

    For a motion command the link has already sent `E`. `sent` and `echoed` are the lines.
    """

    def __init__(self, message: str, *, sent: str, echoed: str) -> None:
        super().__init__(message)
        self.sent = sent
        self.echoed = echoed


class ZeroNotApplied(FarmbotError):
    """`F84` was answered, but no position report showed the axes at 0 within the wait
    (the firmware applies a zero only at its next idle report)."""


class GaveUp(FarmbotError):
    """A command (homing, a move) was still running past its limit: the link stopped the
    firmware (`E`, then `@`) and saw it stop. `stopped` is False when it did not see that."""

    def __init__(self, message: str, *, command: str, stopped: bool) -> None:
        super().__init__(message)
        self.command = command
        self.stopped = stopped


class UnsupportedFirmware(FarmbotError):
    """The firmware's version report (R83) is not a version this driver was written for."""


class LimitError(FarmbotError, ValueError):
    """A commanded position lies outside the gantry's soft limits; nothing was sent."""


class PositionUnknown(FarmbotError):
    """The gantry's position has not been established since the last reset or reconnect."""


class PositionMismatch(FarmbotError):
    """A move ended at `position_mm` instead of `target_mm` (both (x, y, z) in mm)."""

    def __init__(
        self,
        message: str,
        *,
        target_mm: tuple[float, float, float],
        position_mm: tuple[float, float, float],
    ) -> None:
        super().__init__(message)
        self.target_mm = target_mm
        self.position_mm = position_mm


# R03 error codes (firmware 6.6.x)
ERROR_NONE = 0
ERROR_EMERGENCY_STOP = 1
ERROR_TIMEOUT = 2
ERROR_STALL = 3
ERROR_CALIBRATION = 4
ERROR_ABORT = 5
ERROR_INVALID_COMMAND = 14
ERROR_NOT_CONFIGURED = 15
ERROR_STALL_X = 31
ERROR_STALL_Y = 32
ERROR_STALL_Z = 33

ERROR_NAMES: dict[int, str] = {
    ERROR_NONE: "no error",
    ERROR_EMERGENCY_STOP: "emergency stop",
    ERROR_TIMEOUT: "timeout",
    ERROR_STALL: "stall",
    ERROR_CALIBRATION: "calibration error",
    ERROR_ABORT: "aborted",
    ERROR_INVALID_COMMAND: "invalid command",
    ERROR_NOT_CONFIGURED: "not configured",
    ERROR_STALL_X: "stall on X",
    ERROR_STALL_Y: "stall on Y",
    ERROR_STALL_Z: "stall on Z",
}


def error_for_code(code: int, command: str = "", *, axis: str | None = None) -> CommandFailed:
    """The typed exception for `R03 V<code>` in answer to `command`.

    `axis` is the axis named by an R71-R73 timeout report seen during the command, if any.
    Unknown codes give a plain CommandFailed.
    """
    name = ERROR_NAMES.get(code, f"error {code}")
    message = f"{command or 'command'} failed: {name} (R03 V{code})"
    if code == ERROR_EMERGENCY_STOP:
        return EmergencyStopped(message, code=code, command=command)
    if code == ERROR_TIMEOUT:
        return FirmwareTimeout(message, code=code, command=command, axis=axis)
    if code == ERROR_STALL:
        return AxisStalled(message, code=code, command=command, axis=axis)
    if code in (ERROR_STALL_X, ERROR_STALL_Y, ERROR_STALL_Z):
        return AxisStalled(message, code=code, command=command, axis=AXES[code - ERROR_STALL_X])
    if code == ERROR_CALIBRATION:
        return CalibrationFailed(message, code=code, command=command)
    if code == ERROR_ABORT:
        return MoveAborted(message, code=code, command=command)
    if code == ERROR_INVALID_COMMAND:
        return InvalidCommand(message, code=code, command=command)
    if code == ERROR_NOT_CONFIGURED:
        return NotConfigured(message, code=code, command=command)
    return CommandFailed(message, code=code, command=command)
