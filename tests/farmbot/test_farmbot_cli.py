"""`polyprune farmbot emulate` (as a subprocess) and `polyprune hw gantry` against it."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from edge.cli import build_parser, main


@pytest.fixture
def emulator_process(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], str]]:
    """`polyprune farmbot emulate --time-scale 100 --link ...` running; (process, port)."""
    link = tmp_path / "ttyEMU"
    process = subprocess.Popen(
        [sys.executable, "-m", "edge.cli", "farmbot", "emulate", "--time-scale", "100",
         "--link", str(link)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert process.stdout is not None
        first = process.stdout.readline().strip()
        assert first == str(link), process.stderr.read() if process.stderr else ""
        yield process, first
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            process.wait(timeout=10)


def test_emulate_prints_the_port_and_stops_on_sigterm(
    emulator_process: tuple[subprocess.Popen[str], str],
) -> None:
    process, port = emulator_process
    assert Path(port).is_symlink()
    assert Path(port).resolve().as_posix().startswith("/dev/pts/")
    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=10) == 0
    assert not Path(port).exists()  # the link goes with the pty


def test_hw_gantry_against_the_emulator_process(
    emulator_process: tuple[subprocess.Popen[str], str], capsys: pytest.CaptureFixture[str]
) -> None:
    _, port = emulator_process
    status = main(["hw", "gantry", "--port", f"serial://{port}", "--time-scale", "100",
                   "--x", "250", "--y", "120", "--z", "-80"])
    out = capsys.readouterr().out.splitlines()
    assert status == 0
    assert out[1:] == [
        "  connect: firmware=6.6.23.R.genesisK12-47732ea0 parameters=9",
        "  home z: position=X0.00 Y0.00 Z0.00",
        "  home y: position=X0.00 Y0.00 Z0.00",
        "  home x: position=X0.00 Y0.00 Z0.00",
        "  travel: to=X250.00 Y120.00 Z-80.00",
        "  position: position=X250.00 Y120.00 Z-80.00",
        out[-1],
    ]
    assert out[0].startswith(f"  connect serial://{port}: uploading 9 parameters")
    assert out[-1].startswith("hw gantry: done in ") and out[-1].endswith(
        "firmware 6.6.23.R.genesisK12-47732ea0, at X250.00 Y120.00 Z-80.00")


def test_hw_gantry_with_an_in_process_emulator(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["hw", "gantry", "--port", "emulator", "--time-scale", "100",
                 "--param", "MOVEMENT_MAX_SPD_X=800", "--param", "72=800", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["outcome"] == "done" and record["position_mm"] == [100.0, 100.0, -50.0]
    assert [step["name"] for step in record["steps"]] == [
        "emulator", "connect", "home z", "home y", "home x", "travel", "position"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--port", "emulator", "--x", "5000"], "x=5000.00 mm outside 0.00..3200.00 mm"),
        (["--port", "emulator", "--z", "10"], "z=10.00 mm outside"),
        (["--port", "emulator", "--z-soil-mm", "5"], "z_soil_mm must be below"),
        (["--port", "/dev/no-such-port"], "/dev/no-such-port does not exist"),
        (["--port", "tcp://board:23"], "not a serial port URL"),
    ],
)
def test_hw_gantry_bad_input_is_one_line_and_status_2(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["hw", "gantry", *args]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert err.count("\n") == 1


@pytest.mark.parametrize("param", ["NOPE=1", "71", "9999=1"])
def test_hw_gantry_bad_parameter(param: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["hw", "gantry", "--port", "emulator", "--param", param])
    assert exit_info.value.code == 2
    assert "--param" in capsys.readouterr().err


def test_hw_gantry_reports_a_hardware_failure_with_status_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    link = tmp_path / "ttyOLD"
    process = subprocess.Popen(
        [sys.executable, "-m", "edge.cli", "farmbot", "emulate", "--time-scale", "100",
         "--link", str(link), "--firmware-version", "5.0.9.G.old-00000000"],
        stdout=subprocess.PIPE, text=True,
    )
    try:
        assert process.stdout is not None
        port = process.stdout.readline().strip()
        assert main(["hw", "gantry", "--port", port, "--time-scale", "100"]) == 1
        assert "firmware 5.0.9.G.old-00000000 is not supported" in capsys.readouterr().err
    finally:
        process.send_signal(signal.SIGTERM)
        process.wait(timeout=10)


def test_commands_are_registered() -> None:
    parser = build_parser()
    args = parser.parse_args(["farmbot", "emulate", "--time-scale", "50"])
    assert args.time_scale == 50.0
    args = parser.parse_args(["hw", "gantry", "--port", "emulator"])
    assert (args.x, args.y, args.z) == (100.0, 100.0, -50.0)
    with pytest.raises(SystemExit):
        parser.parse_args(["farmbot", "emulate", "--time-scale", "0"])
