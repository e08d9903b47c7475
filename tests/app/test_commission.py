"""`polyprune commission` against the firmware emulator on a pty, as a real board's port:
each step jogs the gantry, measures and writes into the example configuration file, which
keeps its comments and still validates; a refused jog and a skipped step change nothing."""

from __future__ import annotations

import asyncio
import tomllib
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.camera.sources import DirectorySource
from drivers.farmbot.emulator import FirmwareEmulator
from drivers.farmbot.pty_server import PtyServer
from drivers.tools.depth import DepthCalibration
from drivers.tools.emulation import attach_depth_sensor
from edge.app.commission import CommissionAborted, ConfigFile, commission, default_steps
from edge.app.commissioning import missing_measurements
from edge.app.config_edit import set_values
from edge.app.hardware import Hardware
from edge.errors import UserError
from tests.app.conftest import config_toml

EXAMPLE = Path(__file__).resolve().parents[2] / "deploy" / "config.example.toml"
LINK = {"time_scale": 100.0, "command_timeout_s": 2.0}


class ScriptedPrompt:
    """Answers from a list, in order; everything said is kept."""

    def __init__(self, answers: list[str]) -> None:
        self.answers: Iterator[str] = iter(answers)
        self.said: list[str] = []
        self.asked: list[str] = []

    async def ask(self, question: str) -> str:
        self.asked.append(question)
        try:
            return next(self.answers)
        except StopIteration:
            raise CommissionAborted("the script ended") from None

    def say(self, text: str) -> None:
        self.said.append(text)

    def text(self) -> str:
        return "\n".join(self.said)


def real_board_config(tmp_path: Path, port: str, text: str | None = None) -> Path:
    """The example configuration, its FarmBot on `port`, its data in tmp_path."""
    text = EXAMPLE.read_text() if text is None else text
    text = set_values(text, ("hardware",), {"farmbot": f"serial://{port}", "gpio": "mock"})
    text = set_values(text, ("service",), {"data_dir": str(tmp_path / "data")})
    text = set_values(text, ("tools", "nozzle"), {"dose_ml": 50.0})
    path = tmp_path / "polyprune.toml"
    path.write_text(text)
    return path


async def booted(emulator: FirmwareEmulator) -> None:
    while not emulator.booted:
        await asyncio.sleep(0.005)


def pixel_of(x_mm: float, y_mm: float) -> str:
    """The overhead pixel of a gantry position under the test camera (an affine map)."""
    return f"{0.5 * x_mm + 0.03 * y_mm + 10:.1f} {-0.02 * x_mm + 0.5 * y_mm + 20:.1f}"


async def test_every_step_measures_and_writes_into_the_file(tmp_path: Path) -> None:
    emulator = FirmwareEmulator(time_scale=100.0)
    async with PtyServer(emulator, link_path=tmp_path / "ttyACM0") as server:
        await booted(emulator)
        path = real_board_config(tmp_path, server.path)
        original = path.read_text()
        file = ConfigFile(path, env={})
        assert default_steps(file.config) == ["origin", "slots", "camera", "depth", "flow"]
        camera_dir = tmp_path / "camera"
        camera_dir.mkdir()
        cv2.imwrite(str(camera_dir / "now.png"), np.full((60, 80, 3), 90, np.uint8))
        camera = DirectorySource(camera_dir, max_age_s=3600.0, settle_s=0.0)
        # a flat board 45 cm under the sensor at z 0 (z is negative downwards, mm)
        hardware = Hardware(file.config, link_overrides=LINK)
        unwire = attach_depth_sensor(
            emulator, 54, DepthCalibration.fit(list(file.config.tools.depth.calibration)),
            lambda position: 45.0 + position[2] / 10.0)
        prompt = ScriptedPrompt([
            # origin: left jogged and confirmed, right skipped
            "goto 5000 0", "goto 150 10", "y -10", "x 12", "where", "ok", "skip",
            # slots (nozzle, rotary_x, rotary_y): a long low sideways jog is refused
            "goto 25 105 -340", "x 100", "ok", "up", "goto 22 402 -345", "ok", "skip",
            # camera: four marks, one pixel typed wrong and given again
            "up", "goto 200 100", "ok", "seventy", pixel_of(200, 100),
            "goto 1500 100", "ok", pixel_of(1500, 100),
            "goto 200 1400", "ok", pixel_of(200, 1400),
            "goto 1500 1400", "ok", pixel_of(1500, 1400), "done",
            # depth: three heights over the board, by the ruler
            "goto 500 500 0", "ok", "45", "z -100", "ok", "35", "z -150", "ok", "20", "done",
            # flow: two doses into the cup
            "", "44", "", "46", "done",
        ])
        try:
            written = await commission(file, default_steps(file.config), prompt,
                                       captures_dir=tmp_path / "captures", hardware=hardware,
                                       camera=camera)
        finally:
            unwire()
    said = prompt.text()
    assert written == ["tools.halves.left", "slot nozzle", "slot rotary_x",
                       "camera.calibration", "tools.depth.calibration",
                       "tools.nozzle.flow_ml_per_s"], said
    assert "x=5000.00 mm outside 0.00..3200.00 mm" in said  # the soft limits refused it
    assert "below the safe height" in said and "pixel: give 2 numbers" in said
    assert (tmp_path / "captures" / "mark-4.png").is_file()
    doc = tomllib.loads(path.read_text())
    tools = doc["tools"]
    assert tools["halves"]["left"] == {"origin_x_mm": 162.0, "origin_y_mm": 0.0,
                                       "measured": True}
    assert tools["halves"]["right"]["measured"] is False
    assert tools["nozzle"]["slot"] == {"x_mm": 25.0, "y_mm": 105.0, "z_mm": -340.0,
                                       "measured": True}
    assert tools["rotary"]["variants"]["rotary_x"]["slot"]["z_mm"] == -345.0
    assert tools["rotary"]["variants"]["rotary_y"]["slot"]["measured"] is False
    calibration = doc["camera"]["calibration"]
    assert calibration["gantry_mm"] == [[200.0, 100.0], [1500.0, 100.0], [200.0, 1400.0],
                                        [1500.0, 1400.0]]
    assert calibration["overhead_px"][0] == [113.0, 66.0]
    pairs = tools["depth"]["calibration"]
    assert [cm for _, cm in pairs] == [45.0, 35.0, 20.0]  # by raw reading, rising
    assert tools["depth"]["calibration_measured"] is True
    fitted = DepthCalibration.fit([tuple(p) for p in pairs])
    assert fitted.raw_to_cm(fitted.cm_to_raw(30.0)) == pytest.approx(30.0)
    open_s = 50.0 / 57.1
    assert tools["nozzle"]["flow_ml_per_s"] == pytest.approx(90.0 / (2 * open_s), abs=1e-3)
    assert tools["nozzle"]["flow_measured"] is True
    # the rest of the file is as it was: comments, other tables
    text = path.read_text()
    assert "# genesis (encoders)" in text and "# dose into a measuring cup" in text
    assert file.backup is not None and file.backup.read_text() == original
    # what is left is the one skipped slot
    config = ConfigFile(path, env={}).config
    assert missing_measurements(config) == [
        "tools.rotary.variants.rotary_y.slot: the tool slot (x_mm, y_mm, z_mm; then "
        "measured = true)"]
    assert default_steps(config) == ["slots"]
    # the valve was closed at the end, and the gantry made no move outside its limits
    assert emulator.pins.value(8) == 0


async def test_a_file_from_the_defaults_gets_every_sibling_written(tmp_path: Path) -> None:
    """A file without [tools.halves] or rotary variants: writing one half or one slot
    alone would replace the defaults' others, so all are written."""
    emulator = FirmwareEmulator(time_scale=100.0)
    async with PtyServer(emulator, link_path=tmp_path / "ttyACM0") as server:
        await booted(emulator)
        text = config_toml(tmp_path / "data", 1883, farmbot=f"serial://{server.path}")
        # the rack as the defaults give it: no variants, no nozzle slot in the file
        text = text[:text.index("[tools.rotary.variants.rotary_y]")] + \
            text[text.index("[tools.shears]"):]
        text = "\n".join(line for line in text.splitlines()
                         if not line.startswith("slot = "))
        doc = tomllib.loads(text)
        assert "halves" not in doc["tools"] and "variants" not in doc["tools"]["rotary"]
        path = tmp_path / "polyprune.toml"
        path.write_text(text)
        file = ConfigFile(path, env={})
        prompt = ScriptedPrompt(["goto 150 0", "ok", "skip",
                                 "goto 30 110 -300", "ok", "skip", "up",
                                 "goto 21 251 -349", "ok"])
        written = await commission(file, ["origin", "slots"], prompt,
                                   hardware=Hardware(file.config, link_overrides=LINK))
    assert written == ["tools.halves.left", "slot nozzle", "slot rotary_y"], prompt.text()
    tools = tomllib.loads(path.read_text())["tools"]
    assert sorted(tools["halves"]) == ["left", "right"]
    assert tools["halves"]["left"]["measured"] is True
    assert tools["halves"]["right"]["origin_x_mm"] == 1650.0
    assert tools["nozzle"]["slot"]["pull_out_dx_mm"] == 100.0
    assert tools["nozzle"]["slot"]["measured"] is True
    variants = tools["rotary"]["variants"]
    assert variants["rotary_x"]["cut_axis"] == "x" and variants["rotary_x"]["slot"] == {
        "x_mm": 20.0, "y_mm": 400.0, "z_mm": -350.0, "pull_out_dx_mm": 100.0,
        "pull_out_dy_mm": 0.0, "speed_pct": 30.0, "measured": False}
    assert variants["rotary_y"]["slot"]["z_mm"] == -349.0
    assert variants["rotary_y"]["geometry"]["sensor_above_tip_mm"] == 80.0


def test_a_step_that_would_not_validate_writes_nothing(tmp_path: Path) -> None:
    path = real_board_config(tmp_path, "/dev/ttyACM0")
    before = path.read_text()
    file = ConfigFile(path, env={})
    # an origin that puts the half outside the gantry's travel
    with pytest.raises(UserError, match="outside the gantry"):
        file.write([(("tools", "halves", "left"), {"origin_x_mm": 3000.0, "measured": True})])
    assert path.read_text() == before and file.backup is None
    with pytest.raises(UserError, match="cannot read config file"):
        ConfigFile(tmp_path / "missing.toml")


def test_the_command_reads_its_answers_from_the_terminal(tmp_path: Path, monkeypatch,
                                                         capsys) -> None:
    import io

    from edge.cli import main

    path = tmp_path / "polyprune.toml"
    path.write_text(config_toml(tmp_path / "data", 1883))  # the emulator, its own machine
    monkeypatch.setattr("sys.stdin", io.StringIO("\n180\ndone\n"))
    assert main(["commission", str(path), "--step", "flow"]) == 0
    out = capsys.readouterr().out
    assert "written: tools.nozzle.flow_ml_per_s" in out and "commissioned" in out
    nozzle = tomllib.loads(path.read_text())["tools"]["nozzle"]
    assert nozzle["flow_ml_per_s"] == pytest.approx(3600.0) and nozzle["flow_measured"]
    # input that ends mid-step stops it and writes nothing more
    monkeypatch.setattr("sys.stdin", io.StringIO("goto 10 10\n"))
    assert main(["commission", str(path), "--step", "origin"]) == 0
    out = capsys.readouterr().out
    assert "commissioning stopped (input ended)" in out and "written: nothing" in out


def test_a_port_that_cannot_be_opened_is_one_line(tmp_path: Path, monkeypatch, capsys) -> None:
    import io

    from edge.cli import main

    path = real_board_config(tmp_path, str(tmp_path / "no-such-tty"))
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    assert main(["commission", str(path), "--step", "origin"]) == 2
    err = capsys.readouterr().err
    assert err == f"polyprune: hardware.farmbot: serial://{tmp_path}/no-such-tty: " \
                  f"{tmp_path}/no-such-tty does not exist\n"
