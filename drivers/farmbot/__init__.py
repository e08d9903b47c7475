"""The FarmBot link: both sides of the Arduino / Farmduino firmware 6.6.x serial protocol.

- `codec`: the lines on the wire (Command, Report, Position), byte for byte;
- `params`, `motion`, `pins`: the firmware's parameters, speed profile and pins, as data;
- `emulator`: a behavioural emulator of the firmware (with pin hooks), served on a
  pseudo-terminal by `pty_server`; `faults`: its faults on demand;
- `link`: the asyncio serial client (connection state machine, one command in flight,
  e-stop bypassing the queue, reconnects);
- `gantry`: moves in mm with soft limits, homing, pins and servos;
- `cli`: `polyprune farmbot emulate` and `polyprune hw gantry`.
"""

from drivers.farmbot.codec import Command, Position, Report
from drivers.farmbot.emulator import FirmwareEmulator, Geometry
from drivers.farmbot.errors import (
    AxisStalled,
    CommandFailed,
    EchoMismatch,
    EmergencyStopped,
    FarmbotError,
    FirmwareReset,
    FirmwareTimeout,
    FirmwareUnresponsive,
    GaveUp,
    InvalidCommand,
    LimitError,
    LinkLost,
    MoveAborted,
    MoveUnconfirmed,
    NotConfigured,
    PositionMismatch,
    PositionUnknown,
    ReplyLost,
    UnsupportedFirmware,
    ZeroNotApplied,
)
from drivers.farmbot.gantry import Gantry, GantryLimits
from drivers.farmbot.link import FarmbotLink, LinkConfig, LinkState
from drivers.farmbot.pins import PinMode, PinWrite, ServoMove, ValueMode
from drivers.farmbot.pty_server import EmulatorThread, PtyServer

__all__ = [
    "AxisStalled",
    "Command",
    "CommandFailed",
    "EchoMismatch",
    "EmergencyStopped",
    "EmulatorThread",
    "FarmbotError",
    "FarmbotLink",
    "FirmwareEmulator",
    "FirmwareReset",
    "FirmwareTimeout",
    "FirmwareUnresponsive",
    "Gantry",
    "GantryLimits",
    "GaveUp",
    "Geometry",
    "InvalidCommand",
    "LimitError",
    "LinkConfig",
    "LinkLost",
    "LinkState",
    "MoveAborted",
    "MoveUnconfirmed",
    "NotConfigured",
    "PinMode",
    "PinWrite",
    "Position",
    "PositionMismatch",
    "PositionUnknown",
    "PtyServer",
    "ReplyLost",
    "Report",
    "ServoMove",
    "UnsupportedFirmware",
    "ValueMode",
    "ZeroNotApplied",
]
