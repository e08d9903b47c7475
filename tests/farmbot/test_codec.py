"""The codec against lines in the exact format of the real firmware 6.6.23."""

from __future__ import annotations

import math

import pytest

from drivers.farmbot import errors
from drivers.farmbot.codec import (
    CodecError,
    Command,
    Position,
    Report,
    format_host_number,
    format_report_number,
    parse_command,
    parse_report,
    position_of,
)
from drivers.farmbot.emulator import garble

from .conftest import TranscriptLine


def test_every_firmware_line_of_the_transcript_round_trips_byte_for_byte(
    transcript: list[TranscriptLine],
) -> None:
    firmware_lines = [line.text for line in transcript if line.direction == "<<"]
    assert len(firmware_lines) > 200
    for text in firmware_lines:
        report = parse_report(text + "\r\n")
        assert report.format() == text
        assert report.to_bytes() == (text + "\r\n").encode("ascii")


def test_transcript_reports_parse_into_fields() -> None:
    position = parse_report("R82 X18.00 Y10.00 Z0.00 Q11")
    assert (position.code, position.q) == (82, 11)
    assert position_of(position) == Position(18.0, 10.0, 0.0)
    assert parse_report("R85 X0 Y0 Z0 Q0").fields == (("X", 0), ("Y", 0), ("Z", 0))
    stops = parse_report("R81 XA1 XB1 YA1 YB1 ZA1 ZB1 Q6")
    assert stops.as_dict() == {"XA": 1, "XB": 1, "YA": 1, "YB": 1, "ZA": 1, "ZB": 1}
    version = parse_report("R83 6.6.23.R.genesisK12-47732ea0 Q0")
    assert (version.text, version.q) == ("6.6.23.R.genesisK12-47732ea0", 0)
    echo = parse_report("R08 *G00 X10 Y10 Z0 Q6*")
    assert (echo.code, echo.text, echo.q) == (8, "G00 X10 Y10 Z0 Q6", None)
    assert parse_report("R99 error 1").text == "error 1"
    assert parse_report("R03 V1 Q10").get("V") == 1
    assert parse_report("R21 P115 V5556 Q0").as_dict() == {"P": 115, "V": 5556}


def test_reference_number_format() -> None:
    report = Report.of(82, q=0, X=100.0, Y=0.0, Z=-10.0)
    assert report.format() == "R82 X100.00 Y0.00 Z-10.00 Q0"
    assert format_report_number(-0.0) == "0.00"
    assert format_report_number(2.2) == "2.20"
    assert format_report_number(5556) == "5556"


def test_echo_keeps_a_carriage_return_inside() -> None:
    report = parse_report(b"R08 *F83\r*\r\n")
    assert report.text == "F83\r"
    assert report.format() == "R08 *F83\r*"


def test_host_commands_of_the_transcript() -> None:
    assert Command.make("G00", X=10, Y=10, Z=0).tagged(4).encode() == "G00 X10 Y10 Z0 Q4"
    assert Command.make("F22", P=2, V=1).tagged(5).encode() == "F22 P2 V1 Q5"
    assert Command("F82").tagged(7).encode() == "F82 Q7"
    assert Command("F83").encode() == "F83"
    assert Command("F09").tagged(9).to_bytes() == b"F09 Q9\n"


def test_host_numbers_are_short_and_finite() -> None:
    assert format_host_number(10.0) == "10"
    assert format_host_number(10.5) == "10.5"
    assert format_host_number(-2.25) == "-2.25"
    assert format_host_number(-0.001) == "0"
    assert format_host_number(7) == "7"
    for bad in (math.nan, math.inf):
        with pytest.raises(ValueError):
            format_host_number(bad)


def test_commands_refuse_what_the_firmware_would_misread() -> None:
    with pytest.raises(ValueError, match="command letter"):
        Command("F41", (("E", 1),))  # E is the emergency-stop byte
    with pytest.raises(ValueError, match="command letter"):
        Command("F41", (("Q", 1),))  # the tag is set with tagged()
    with pytest.raises(ValueError, match="command code"):
        Command("M03")
    with pytest.raises(ValueError, match="buffer"):
        Command("G00", tuple(("X", 1.25) for _ in range(30))).encode()


def test_firmware_side_parsing() -> None:
    parsed = parse_command("G00 X10 Y10.5 K7 Q6")
    assert parsed.code == "G00"
    assert parsed.values == {"X": 10.0, "Y": 10.5}  # K is not a command letter: ignored
    assert parsed.q == 6
    assert not parsed.has("Z")
    assert parse_command("G0 X1O").values == {"X": 1.0}  # atof stops at the O
    assert parse_command("F9").code == "F09"
    for bad in ("", "HELLO", "X10", "G", "Gxx"):
        with pytest.raises(CodecError):
            parse_command(bad)


@pytest.mark.parametrize(
    "line",
    [
        "",
        "R8 Q1",
        "R82 X1O.00 Y0.00 Z0.00 Q1",
        "R08 *unterminated",
        "R83 Q1",
        "X82 X0.00",
        "R02 Q7\x00",
    ],
)
def test_malformed_lines_raise_codec_error(line: str) -> None:
    with pytest.raises(CodecError):
        parse_report(line)


def test_line_noise_is_a_codec_error() -> None:
    with pytest.raises(CodecError, match="non-ASCII"):
        parse_report(garble(b"R02 Q7\r\n"))


@pytest.mark.parametrize(
    ("code", "kind", "axis"),
    [
        (1, errors.EmergencyStopped, None),
        (2, errors.FirmwareTimeout, None),
        (3, errors.AxisStalled, None),
        (4, errors.CalibrationFailed, None),
        (5, errors.MoveAborted, None),
        (14, errors.InvalidCommand, None),
        (15, errors.NotConfigured, None),
        (31, errors.AxisStalled, "x"),
        (32, errors.AxisStalled, "y"),
        (33, errors.AxisStalled, "z"),
        (77, errors.CommandFailed, None),
    ],
)
def test_r03_codes_map_to_typed_errors(code: int, kind: type, axis: str | None) -> None:
    exc = errors.error_for_code(code, "G00 X1 Y0 Z0 Q3")
    assert type(exc) is kind
    assert exc.code == code
    assert getattr(exc, "axis", None) == axis
    assert f"R03 V{code}" in str(exc)


def test_timeout_error_names_the_axis_of_its_r7x_report() -> None:
    exc = errors.error_for_code(2, "G00 X1 Y9 Z0 Q3", axis="y")
    assert isinstance(exc, errors.FirmwareTimeout)
    assert exc.axis == "y"
