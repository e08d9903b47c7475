"""Lines of the FarmBot firmware protocol (6.6.x): host commands and firmware reports.

Host to firmware: `G00 X10 Y10 Z0 Q4` + LF. A code (`G..` or `F..`), then tokens of one
letter and a number, then the tag `Q<n>` that the firmware echoes on the command's reports.
Firmware to host: `R82 X10.00 Y10.00 Z0.00 Q6` + CR LF. Positions print with two decimals,
counts and parameter values as integers; `R99 <text>`, `R83 <version> Q<q>` and
`R08 *<line as received>*` carry text.

`Report.format()` reproduces the firmware's bytes exactly (the emulator uses it) and
`parse_report()` reads them (the link uses it); a line that is not in that format raises
CodecError, which the link logs and skips.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, field

MAX_INPUT_CHARS = 100  # the firmware's input buffer; longer input is cut and executed anyway
HOST_EOL = "\n"
FIRMWARE_EOL = "\r\n"

# Bytes the firmware acts on wherever they appear in its input: never part of a command line.
EMERGENCY_STOP_BYTE = b"E"
ABORT_BYTE = b"@"

COMMAND_LETTERS = frozenset("XYZABCSPVWTMQ")  # E is left out on purpose: it is the e-stop byte

# Report codes of firmware 6.6.x
R_IDLE = 0
R_STARTED = 1
R_DONE = 2
R_ERROR = 3
R_BUSY = 4
R_AXIS_STATE = 5
R_CALIBRATION_STATE = 6
R_RETRY = 7
R_ECHO = 8
R_INVALID = 9
R_HOMED_X, R_HOMED_Y, R_HOMED_Z = 11, 12, 13
R_CLAMPED_X, R_CLAMPED_Y, R_CLAMPED_Z = 15, 16, 17
R_PARAMS_DONE = 20
R_PARAM = 21
R_PARAM_CALIBRATED = 23
R_PIN = 41
R_PIN_REPORT = 61
R_TIMEOUT_X, R_TIMEOUT_Y, R_TIMEOUT_Z = 71, 72, 73
R_END_STOPS = 81
R_POSITION = 82
R_VERSION = 83
R_ENCODERS_MM = 84
R_ENCODERS_RAW = 85
R_ABORTED = 86
R_ESTOPPED = 87
R_NOT_CONFIGURED = 88
R_DEBUG = 99

KNOWN_REPORTS = frozenset(
    {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 15, 16, 17, 20, 21, 23, 41, 61, 71, 72, 73,
     81, 82, 83, 84, 85, 86, 87, 88, 99}
)
_TEXT_REPORTS = frozenset({R_ECHO, R_VERSION, R_DEBUG})

_CODE_RE = re.compile(r"R(\d\d)\Z")
_FIELD_RE = re.compile(r"([A-Z]{1,2})(-?\d+(?:\.\d+)?)\Z")
_NUMBER_PREFIX_RE = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)")


class CodecError(ValueError):
    """A line that is not in the firmware's format (garbled, cut, or not ASCII)."""


Number = int | float


def format_report_number(value: Number) -> str:
    """A report number as the firmware prints it: floats with two decimals, ints as they are."""
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, int):
        return str(value)
    text = f"{value:.2f}"
    return "0.00" if text == "-0.00" and value == 0 else text


def format_host_number(value: Number) -> str:
    """A command argument: at most two decimals, no trailing zeros (`10`, `10.5`, `-2.25`)."""
    if isinstance(value, bool) or not math.isfinite(value):
        raise ValueError(f"not a finite number: {value!r}")
    if isinstance(value, int):
        return str(value)
    text = f"{value:.2f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


@dataclass(frozen=True)
class Command:
    """A host command: `code` ("G00", "F22", ...), ordered `params` and the tag `q` (or None).

    Example: ``Command("G00", (("X", 10), ("Y", 10), ("Z", 0)), q=4).encode()`` is
    ``"G00 X10 Y10 Z0 Q4"``.
    """

    code: str
    params: tuple[tuple[str, Number], ...] = ()
    q: int | None = None

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[GF]\d\d", self.code):
            raise ValueError(f"not a command code: {self.code!r}")
        for letter, _ in self.params:
            if letter not in COMMAND_LETTERS or letter == "Q":
                raise ValueError(f"{self.code}: not a command letter: {letter!r}")

    @classmethod
    def make(cls, code: str, **params: Number) -> Command:
        """`Command.make("F22", P=2, V=1)`: keyword order is the order on the wire."""
        return cls(code, tuple(params.items()))

    def tagged(self, q: int) -> Command:
        """The same command with tag `q`."""
        return Command(self.code, self.params, q)

    def get(self, letter: str, default: Number | None = None) -> Number | None:
        """The value of `letter`, or `default`."""
        for key, value in self.params:
            if key == letter:
                return value
        return default

    def encode(self) -> str:
        """The line without its end: `G00 X10 Y10 Z0 Q4`."""
        parts = [self.code, *(f"{k}{format_host_number(v)}" for k, v in self.params)]
        if self.q is not None:
            parts.append(f"Q{self.q}")
        line = " ".join(parts)
        if len(line) >= MAX_INPUT_CHARS:
            raise ValueError(f"command longer than the firmware's buffer: {line!r}")
        return line

    def to_bytes(self) -> bytes:
        """The line as sent: ASCII, ended by LF only."""
        return (self.encode() + HOST_EOL).encode("ascii")


@dataclass(frozen=True)
class ParsedCommand:
    """A command line as the firmware reads it: `code` canonical ("G00"), `values` per letter.

    Unknown letters are ignored, a number that does not parse reads as 0 (as atof does), a
    letter without a tag gives `q` = 0.
    """

    code: str
    values: dict[str, float] = field(default_factory=dict)
    q: int = 0

    def has(self, letter: str) -> bool:
        """Whether `letter` appeared in the line."""
        return letter in self.values

    def get(self, letter: str, default: float = 0.0) -> float:
        """The value of `letter`, `default` if it was left out."""
        return self.values.get(letter, default)


def _atof(text: str) -> float:
    match = _NUMBER_PREFIX_RE.match(text)
    return float(match.group(0)) if match else 0.0


def parse_command(line: str) -> ParsedCommand:
    """Read a command line the way the firmware does (CodecError if the code is not G/F<n>)."""
    tokens = line.strip().split()
    if not tokens:
        raise CodecError("empty command")
    head = tokens[0]
    if len(head) < 2 or head[0] not in "GF" or not head[1:].isdigit():
        raise CodecError(f"unknown command {head!r}")
    code = f"{head[0]}{int(head[1:]):02d}"
    values: dict[str, float] = {}
    q = 0
    for token in tokens[1:]:
        letter = token[0]
        if letter == "Q":
            q = int(_atof(token[1:]))
        elif letter in COMMAND_LETTERS:
            values[letter] = _atof(token[1:])
    return ParsedCommand(code, values, q)


@dataclass(frozen=True)
class Report:
    """A firmware report line.

    `code` is the number after R (82 for `R82 ...`), `fields` the ordered letter-number pairs
    (ints print as ints, floats with two decimals), `q` the tag (None when the line has
    none, as R08 and R99), `text` the text of R08, R83 and R99.
    """

    code: int
    fields: tuple[tuple[str, Number], ...] = ()
    q: int | None = None
    text: str | None = None

    @classmethod
    def of(cls, code: int, q: int | None = None, **fields: Number) -> Report:
        """`Report.of(82, q=6, X=10.0, Y=10.0, Z=0.0)`; keyword order is the line's order."""
        return cls(code, tuple(fields.items()), q)

    @property
    def name(self) -> str:
        """`"R82"`."""
        return f"R{self.code:02d}"

    def get(self, key: str, default: Number | None = None) -> Number | None:
        """The value of field `key` ("X", "XA", ...), or `default`."""
        for k, value in self.fields:
            if k == key:
                return value
        return default

    def as_dict(self) -> dict[str, Number]:
        """The fields as a dict."""
        return dict(self.fields)

    def format(self) -> str:
        """The line as the firmware prints it, without CR LF."""
        if self.code == R_ECHO:
            return f"R08 *{self.text or ''}*"
        parts = [self.name]
        if self.text is not None:
            parts.append(self.text)
        parts.extend(f"{k}{format_report_number(v)}" for k, v in self.fields)
        if self.q is not None:
            parts.append(f"Q{self.q}")
        return " ".join(parts)

    def to_bytes(self) -> bytes:
        """The line as sent by the firmware: ASCII, ended by CR LF."""
        return (self.format() + FIRMWARE_EOL).encode("ascii")


_BARE_TAG = re.compile(r" Q\d+\Z")
NON_REPORT_LINES = frozenset({"", "home"})  # printed by the firmware itself (F81, F31)


def is_plain_firmware_line(text: str) -> bool:
    """Whether `text` is one of the firmware's own lines that are not reports: the empty
    line after `R99 handler == NULL`, F81's `home`, and F84's bare ` Q<n>` (no axis)."""
    return text in NON_REPORT_LINES or _BARE_TAG.match(text) is not None


def decode_line(raw: bytes) -> str:
    """A received line (without its LF) as text; CodecError if it holds non-ASCII bytes."""
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError as exc:
        raise CodecError(f"non-ASCII bytes in line {raw!r}") from exc
    if text.endswith("\r"):
        text = text[:-1]
    return text


def parse_report(line: str | bytes) -> Report:
    """Parse one firmware line (with or without its CR LF) into a Report.

    Raises CodecError for anything that is not a well-formed report: garbled bytes, a
    missing or malformed code, or a field that is not a letter and a number.
    """
    text = decode_line(line.rstrip(b"\n")) if isinstance(line, bytes) else line.rstrip("\n")
    if text.endswith("\r"):
        text = text[:-1]
    if not text:
        raise CodecError("empty line")
    if any(ch < " " and ch != "\r" for ch in text) or "\x7f" in text:
        raise CodecError(f"control characters in line {text!r}")
    head, _, rest = text.partition(" ")
    match = _CODE_RE.match(head)
    if match is None:
        raise CodecError(f"not a report code: {head!r} in {text!r}")
    code = int(match.group(1))
    if code == R_ECHO:
        if len(rest) < 2 or not (rest.startswith("*") and rest.endswith("*")):
            raise CodecError(f"malformed echo {text!r}")
        return Report(code, (), None, rest[1:-1])
    if code == R_DEBUG:
        return Report(code, (), None, rest)
    tokens = rest.split()
    q: int | None = None
    if tokens and re.fullmatch(r"Q\d+", tokens[-1]):
        q = int(tokens.pop()[1:])
    if code == R_VERSION:
        if len(tokens) != 1:
            raise CodecError(f"malformed version report {text!r}")
        return Report(code, (), q, tokens[0])
    fields: list[tuple[str, Number]] = []
    for token in tokens:
        fmatch = _FIELD_RE.match(token)
        if fmatch is None:
            raise CodecError(f"malformed field {token!r} in {text!r}")
        key, number = fmatch.groups()
        fields.append((key, float(number) if "." in number else int(number)))
    return Report(code, tuple(fields), q)


@dataclass(frozen=True)
class Position:
    """A gantry position in mm, in FarmBot coordinates (z is 0 at the top, negative below)."""

    x_mm: float
    y_mm: float
    z_mm: float

    def as_tuple(self) -> tuple[float, float, float]:
        """(x_mm, y_mm, z_mm)."""
        return (self.x_mm, self.y_mm, self.z_mm)

    def __str__(self) -> str:
        return f"X{self.x_mm:.2f} Y{self.y_mm:.2f} Z{self.z_mm:.2f}"


def position_of(report: Report) -> Position:
    """The position of an R82 (or R84) report; CodecError if an axis is missing."""
    values = [report.get(axis) for axis in "XYZ"]
    if any(v is None for v in values):
        raise CodecError(f"position report without X, Y and Z: {report.format()!r}")
    x, y, z = (float(v) for v in values if v is not None)
    return Position(x, y, z)


def split_lines(buffer: bytearray) -> Iterable[bytes]:
    """Remove and yield every complete line (ended by LF, the LF dropped) from `buffer`."""
    while True:
        end = buffer.find(b"\n")
        if end < 0:
            return
        line = bytes(buffer[:end])
        del buffer[: end + 1]
        yield line
