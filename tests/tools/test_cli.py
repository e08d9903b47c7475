"""`polyprune hw rotary|shears|nozzle|depth` against an in-process emulator, beside `hw gantry`;
and the ToolKit's explicit shutdown path."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from gpiozero.pins.mock import MockFactory

from drivers.tools.errors import DeviceClosed
from edge.cli import build_parser, main

from .conftest import Rig, fast_config

FAST_TOML = """
[tools.rotary]
spin_up_s = 0.0
[tools.rotary.variants.rotary_x]
cut_axis = "x"
slot = { x_mm = 20, y_mm = 400, z_mm = -60, speed_pct = 100, pull_out_dx_mm = 60 }
[tools.rotary.variants.rotary_y]
cut_axis = "y"
slot = { x_mm = 20, y_mm = 250, z_mm = -60, speed_pct = 100, pull_out_dx_mm = 60 }
[tools.shears]
close_s = 0.02
reopen_s = 0.02
settle_s = 0.0
[tools.nozzle]
flow_ml_per_s = 2000.0
valve_max_open_s = 1.0
"""
EMULATOR = ["--port", "emulator", "--time-scale", "100", "--json"]


@pytest.fixture
def fast_toml(tmp_path: Path) -> Path:
    path = tmp_path / "config.toml"
    path.write_text(FAST_TOML, encoding="utf-8")
    return path


def _record(capsys: pytest.CaptureFixture[str]) -> dict:
    return json.loads(capsys.readouterr().out)


def test_hw_group_holds_gantry_and_the_tool_parts() -> None:
    parser = build_parser()
    for part in ("gantry", "rotary", "shears", "nozzle", "depth", "tool"):
        args = parser.parse_args(["hw", part, "--port", "emulator"])
        assert args.hw_command == part


def test_hw_depth_prints_the_reading(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["hw", "depth", *EMULATOR, "--emulated-depth-cm", "25", "--at-cm", "30", "40"]) == 0
    record = _record(capsys)
    assert record["part"] == "depth" and record["outcome"] == "done"
    measured = next(s for s in record["steps"] if s["name"] == "measure depth")
    assert measured["detail"]["depth_cm"] == pytest.approx(25.0, abs=0.3)
    assert [s["name"] for s in record["steps"]] == ["travel to measure", "measure depth",
                                                     "make safe"]


def test_hw_rotary_mounts_runs_and_returns(
    fast_toml: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["hw", "rotary", *EMULATOR, "--config", str(fast_toml), "--run-s", "0.05",
                 "--variant", "rotary_y"]) == 0
    record = _record(capsys)
    assert [s["name"] for s in record["steps"]] == ["mount", "motor on", "motor off",
                                                     "return tool", "make safe"]
    assert record["steps"][0]["detail"]["actions"] == ["mount rotary_y"]


def test_hw_rotary_prune_prints_the_prune_record(
    fast_toml: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["hw", "rotary", *EMULATOR, "--config", str(fast_toml),
                 "--center-cm", "40", "60", "--point-cm", "40", "70"]) == 0
    record = _record(capsys)
    assert record["outcome"] == "done" and record["variant"] == "rotary_x"
    assert record["depth_cm"] == pytest.approx(20.0, abs=0.3)


def test_hw_shears_and_nozzle(fast_toml: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["hw", "shears", *EMULATOR, "--config", str(fast_toml),
                 "--cut-angle-deg", "30"]) == 0
    record = _record(capsys)
    assert [s["name"] for s in record["steps"]] == ["orient", "tilt", "close and reopen", "stow",
                                                     "make safe"]
    assert record["steps"][0]["detail"]["servo_angle_deg"] == 30.0
    assert main(["hw", "nozzle", *EMULATOR, "--config", str(fast_toml), "--dose-ml", "100"]) == 0
    record = _record(capsys)
    assert record["steps"][0]["detail"]["open_s"] == pytest.approx(0.05)


def test_hw_bad_input_exits_2_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[tools.shears.tilt]\nkind = 'firmware'\npin = 7\n", encoding="utf-8")
    assert main(["hw", "shears", *EMULATOR, "--config", str(bad)]) == 2
    assert "shears.tilt.firmware.pin" in capsys.readouterr().err
    assert main(["hw", "rotary", *EMULATOR, "--variant", "rotary_z"]) == 2
    assert "--variant rotary_z: unknown" in capsys.readouterr().err
    assert main(["hw", "rotary", *EMULATOR, "--center-cm", "1", "2"]) == 2
    assert "both --center-cm and --point-cm" in capsys.readouterr().err


def test_hw_depth_out_of_range_fails_with_the_record(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["hw", "depth", *EMULATOR, "--emulated-depth-cm", "70"]) == 1
    captured = capsys.readouterr()
    assert json.loads(captured.out)["outcome"] == "failed"
    assert "outside the valid range 10-40 cm" in captured.err


async def test_shutdown_makes_safe_then_closes_gpio_parts(
    rig: Rig, mock_factory: MockFactory
) -> None:
    config = fast_config(rotary={"motor": {"kind": "gpio", "pin": 17}},
                         nozzle={"valve": {"kind": "gpio", "pin": 22}})
    tools = await rig.toolkit(config, pin_factory=mock_factory, mounted=None)
    await tools.rotary.spin(True)
    await tools.nozzle.open()
    await tools.shears.tilt_to_cut()
    await tools.shutdown()
    states = {pin: [s.state for s in mock_factory.pin(pin).states] for pin in (17, 22)}
    assert states[17] == [0.0, 1.0, 0.0]  # on, then off (made safe)
    assert states[22] == [0.0, 1.0, 0.0]
    assert mock_factory.pin(17).function == "input"  # released by close
    assert mock_factory.pin(22).function == "input"
    assert rig.emulator.pins.servo_angle(6) == 0  # firmware servos stowed while the link is up
    with pytest.raises(DeviceClosed):
        await tools.rotary.spin(True)
    await tools.shutdown()  # twice is harmless
    tools.close_now()


def test_sigterm_mid_run_turns_the_motor_off_before_exit(fast_toml: Path) -> None:
    process = subprocess.Popen(
        [sys.executable, "-m", "edge.cli", "-vv", "hw", "rotary", *EMULATOR,
         "--config", str(fast_toml), "--run-s", "8"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert process.stderr is not None
        seen = []
        for line in process.stderr:
            seen.append(line)
            if ">> F41 P48 V1 M0" in line:  # the motor is running
                process.send_signal(signal.SIGTERM)
                break
        rest = process.stderr.read()
        assert process.wait(timeout=20) == 130
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert any(">> F41 P48 V1 M0" in line for line in seen)
    after = rest.splitlines()
    off = next(n for n, line in enumerate(after) if ">> F41 P48 V0 M0" in line)
    closed = next(n for n, line in enumerate(after) if "ready -> closed" in line)
    assert off < closed  # the motor was switched off over the link before it closed


def test_hw_prints_a_line_per_step_and_a_short_record(
    fast_toml: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["hw", "rotary", "--port", "emulator", "--time-scale", "100", "--config",
                 str(fast_toml), "--run-s", "0.05"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("  connect ")
    assert lines[1].startswith("  connect: firmware 6.6.23")
    steps = [line.split(":")[0].strip() for line in lines[2:-1]]
    assert steps == ["mount", "motor on", "motor off", "return tool", "make safe"]
    assert "(mount rotary_x)" in lines[2]
    assert lines[-1].startswith("hw rotary (rotary): done in ") and "5 steps" in lines[-1]


def test_hw_tool_names_and_returns_a_tool_left_on_the_mount(
    fast_toml: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["hw", "tool", *EMULATOR, "--config", str(fast_toml)]) == 0
    record = _record(capsys)
    assert record["mounted"] == "None" and record["steps"][0]["detail"]["tool_present"] is False
    assert main(["hw", "tool", *EMULATOR, "--config", str(fast_toml), "--mounted",
                 "rotary_x"]) == 1  # the pin sees no tool: it cannot be rotary_x
    assert "no tool is on the UTM, so it is not rotary_x" in capsys.readouterr().err
    assert main(["hw", "tool", *EMULATOR, "--config", str(fast_toml), "--return"]) == 2
    assert "--return needs --mounted NAME" in capsys.readouterr().err
    assert main(["hw", "tool", *EMULATOR, "--mounted", "rotary_q"]) == 2
    assert "--mounted rotary_q: not a tool of the rack" in capsys.readouterr().err


def test_hw_rotary_against_farmbot_emulate_with_its_rack(
    tmp_path: Path, fast_toml: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    link = tmp_path / "ttyRACK"
    process = subprocess.Popen(
        [sys.executable, "-m", "edge.cli", "farmbot", "emulate", "--time-scale", "100",
         "--link", str(link), "--rack", "--config", str(fast_toml)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert process.stdout is not None
        assert process.stdout.readline().strip() == str(link)
        assert main(["hw", "rotary", "--port", f"serial://{link}", "--time-scale", "100",
                     "--config", str(fast_toml), "--run-s", "0.05", "--json"]) == 0
        record = _record(capsys)
        assert record["outcome"] == "done"
        assert record["steps"][0]["detail"]["actions"] == ["mount rotary_x"]
    finally:
        process.send_signal(signal.SIGTERM)
        process.wait(timeout=10)
