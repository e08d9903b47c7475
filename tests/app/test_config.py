"""The TOML configuration: the example file, errors naming the key path, environment
overrides for secrets, and `polyprune check-config`."""

from __future__ import annotations

import datetime as dt
import re
from pathlib import Path

import pytest

from edge.app.config import load_config
from edge.cli import main
from edge.errors import UserError

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "deploy" / "config.example.toml"


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "config.toml"
    path.write_text(text)
    return path


def test_the_example_config_is_valid() -> None:
    config = load_config(EXAMPLE, env={})
    assert config.garden.cycle_start == dt.date(2026, 5, 1)
    assert config.schedule.irrigation_time == dt.time(9, 0)
    assert config.schedule.dose_ml == 200.0 and config.schedule.capture_every_min == 60
    assert config.schedule.estimate_time == dt.time(19, 0)
    assert (config.schedule.prune_first_day, config.schedule.prune_every_days) == (30, 5)
    assert config.garden.cycle_days == 60
    assert config.journal_path == Path("/var/lib/polyprune/journal.sqlite")


def installed_example(tmp_path: Path) -> Path:
    """The example as install.sh puts it, with the models where this checkout has them."""
    text = EXAMPLE.read_text().replace("/opt/polyprune/models/", f"{ROOT / 'models'}/")
    return write(tmp_path, text.replace('"/var/lib/polyprune"', f'"{tmp_path / "data"}"'))


def test_check_config_exit_status(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-config", str(installed_example(tmp_path))]) == 0
    out = capsys.readouterr().out
    assert "ok" in out and "not commissioned: the service will not move it" in out
    bad = write(tmp_path, '[garden]\ncycle_start = 2026-05-01\n[mqtt]\nport = 70000\n'
                          'colour = "red"\n')
    assert main(["check-config", str(bad)]) != 0
    err = capsys.readouterr().err
    assert f"{bad}: mqtt.port: Input should be less than or equal to 65535" in err
    assert f"{bad}: mqtt.colour: Extra inputs are not permitted" in err


@pytest.mark.parametrize(("text", "expected"), [
    ("[garden]\n", "garden.cycle_start: Field required"),
    ('[garden]\ncycle_start = 2026-05-01\ntimezone = "Mars/Olympus"\n',
     "garden.timezone: unknown time zone 'Mars/Olympus'"),
    ('[garden]\ncycle_start = 2026-05-01\nid = "a/b"\n', "garden.id: use letters"),
    ("[garden]\ncycle_start = 2026-05-01\n[schedule]\ndose_ml = -1\n",
     "schedule.dose_ml: Input should be greater than 0"),
    ("[garden]\ncycle_start = 2026-05-01\n[schedule]\nprune_time = 18:00:00\n",
     "schedule: prune_time must be after estimate_time"),
    ('[garden]\ncycle_start = 2026-05-01\n[hardware]\nfarmbot = "/dev/ttyACM0"\n',
     "hardware.farmbot: use 'emulator' or serial:///dev/"),
    ('[garden]\ncycle_start = 2026-05-01\n[camera]\nsource = "ftp://cam"\n',
     "camera.source: use http://"),
    ('[garden]\ncycle_start = 2026-05-01\nhalf = "middle"\n',
     "garden.half 'middle' is not one of tools.halves"),
    ("[garden]\ncycle_start = 2026-05-01\n[tools.nozzle]\ndose_ml = 0\n",
     "tools.nozzle.dose_ml: Input should be greater than 0"),
    ("[garden\n", "not valid TOML"),
    ("[garden]\ncycle_start = 2026-05-01\n[camera.calibration]\n"
     "gantry_mm = [[0, 0], [100, 100], [200, 200]]\noverhead_px = [[0, 0], [9, 9], [18, 18]]\n",
     "camera.calibration: calibration points are collinear"),
    ("[garden]\ncycle_start = 2026-05-01\n[camera.calibration]\n"
     "gantry_mm = [[0, 0], [100, 0], [0, 100], [100, 100]]\n"
     "overhead_px = [[0, 0], [9, 0], [0, 9], [40, 40]]\n",
     "camera.calibration: the pairs do not fit one affine map"),
    ('[garden]\ncycle_start = 2026-05-01\nhalf = "right"\n[hardware]\nx_max_mm = 2900\n',
     "tools.halves.right spans x 1650..3150 mm, outside the gantry's 0..2900 mm"),
    ('[garden]\ncycle_start = 2026-05-01\n[perception]\nservo_failure = "guess"\n',
     "perception.servo_failure: Input should be 'skip', 'operator' or 'planned'"),
])
def test_errors_name_the_key_path(tmp_path: Path, text: str, expected: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(UserError) as caught:
        load_config(path, env={})
    assert expected in str(caught.value)
    assert str(path) in str(caught.value)


def test_secrets_come_from_the_environment_and_credentials(tmp_path: Path) -> None:
    path = write(tmp_path, '[garden]\ncycle_start = 2026-05-01\n[mqtt]\nusername = "u"\n'
                           'password = "from-file"\n')
    assert load_config(path, env={}).mqtt.password == "from-file"
    env = {"POLYPRUNE_MQTT_PASSWORD": "from-env", "POLYPRUNE_MQTT_PORT": "8883"}
    config = load_config(path, env=env)
    assert config.mqtt.password == "from-env" and config.mqtt.port == 8883
    creds = tmp_path / "creds"
    creds.mkdir()
    (creds / "mqtt_password").write_text("from-credential\n")
    config = load_config(path, env={"CREDENTIALS_DIRECTORY": str(creds)})
    assert config.mqtt.password == "from-credential"
    with pytest.raises(UserError, match=r"mqtt\.port"):
        load_config(path, env={"POLYPRUNE_MQTT_PORT": "not-a-port"})


def test_the_twin_cut_models_come_from_the_configuration() -> None:
    from edge.app.demo import DemoOptions, half_config

    config = half_config(DemoOptions(tool="shears", reach_cm=3.5, take_probability=0.5,
                                     out=Path("unused")), "pruned", "right", "analytic")
    assert config.twin.shears_reach_cm == 3.5 and config.twin.shears_take_probability == 0.5
    assert config.twin.rotary_reach_cm == 4.0
    models = config.twin.cut_models()
    assert models["rotary"].recovery_days == 10 and models["shears"].recovery_days == 0
    healing = half_config(DemoOptions(tool="shears", recovery_days=3, out=Path("unused")),
                          "pruned", "right", "analytic")
    assert healing.twin.cut_models()["shears"].recovery_days == 3


def test_the_demo_passes_how_the_policy_cuts_to_its_halves() -> None:
    from edge.app.demo import DemoOptions, half_config
    from edge.errors import UserError

    options = DemoOptions(cuts_per_plant="per-window", over_representation="normalised",
                          out=Path("unused"))
    garden = half_config(options, "pruned", "right", "analytic").garden
    assert garden.cuts_per_plant == "per-window" and garden.over_representation == "normalised"
    plain = half_config(DemoOptions(out=Path("unused")), "pruned", "right", "analytic").garden
    assert plain.cuts_per_plant == "one" and plain.over_representation == "canopy"
    with pytest.raises(UserError, match="--cuts-per-plant must be one or per-window"):
        DemoOptions(cuts_per_plant="twice", out=Path("unused"))
    with pytest.raises(UserError, match="--over-representation must be canopy or normalised"):
        DemoOptions(over_representation="cells", out=Path("unused"))


def test_check_config_lists_what_is_still_to_be_measured(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["check-config", str(installed_example(tmp_path))]) == 0
    notes = [line for line in capsys.readouterr().out.splitlines() if "not commissioned:" in line]
    for key in ("tools.halves.left", "tools.rotary.variants.rotary_x.slot",
                "tools.rotary.variants.rotary_y.slot", "tools.nozzle.slot", "camera.calibration",
                "tools.depth.calibration", "tools.nozzle.flow_ml_per_s"):
        assert any(f"not commissioned: {key}:" in line for line in notes), key


def test_check_config_checks_what_run_needs(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """An unreadable placement, a missing model, a camera folder that is not there: run would
    stop at each, so check-config does too (exit 2, every problem named)."""
    placement = tmp_path / "bed.json"
    placement.write_text("{not json")
    text = installed_example(tmp_path).read_text()
    text = text.replace('placement = "paper-20"', f'placement = "{placement}"')
    text = text.replace(f"{ROOT / 'models'}/segmentation.onnx", str(tmp_path / "none.onnx"))
    text = text.replace('source = "http://camera.garden.lan/snapshot.jpg"',
                        f'source = "dir:{tmp_path / "no-such-folder"}"')
    bad = write(tmp_path, text)
    assert main(["check-config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}: garden.placement: {placement}: not valid JSON" in err
    assert f"{bad}: perception.model: model card {tmp_path / 'none.json'} cannot be read" in err
    assert f"{bad}: camera.source: the folder {tmp_path / 'no-such-folder'} does not exist" \
        in err


def test_the_firmware_parameters_are_configuration(tmp_path: Path) -> None:
    from drivers.farmbot import params as P

    base = "[garden]\ncycle_start = 2026-05-01\n[hardware.firmware]\n"
    genesis = load_config(write(tmp_path, base), env={}).hardware.firmware
    assert genesis.values() == P.GENESIS_ENCODERS
    express = load_config(write(tmp_path, base + 'preset = "express"\n'
                                "[hardware.firmware.parameters]\nMOVEMENT_MAX_SPD_X = 800\n"),
                          env={}).hardware.firmware
    assert express.values()[P.MAX_SPD_X] == 800
    assert express.values()[85] == 30  # the Express's stall detection
    for extra, expected in (
        ('preset = "mega"\n', "hardware.firmware.preset: unknown preset 'mega'"),
        ("[hardware.firmware.parameters]\nMOVEMENT_MAX_SPEED_X = 1\n",
         "MOVEMENT_MAX_SPEED_X: not a firmware parameter"),
        ("[hardware.firmware.parameters]\nMOVEMENT_STEP_PER_MM_X = 0\n",
         "MOVEMENT_STEP_PER_MM_X (55): 0 outside 1..32767"),
        ("[hardware.firmware.parameters]\nPARAM_CONFIG_OK = 1\n",
         "PARAM_CONFIG_OK: the link sets it itself"),
        ("[hardware.firmware.parameters]\nPIN_GUARD_1_TIME_OUT = 600\n",
         "PIN_GUARD_1_TIME_OUT: the water valve's pin guard needs 11"),
        ("[hardware.firmware.parameters]\nPIN_GUARD_2_PIN_NR = 9\n",
         "PIN_GUARD_2_PIN_NR: the rotary motor's pin guard needs 48"),
    ):
        with pytest.raises(UserError, match=re.escape(expected)):
            load_config(write(tmp_path, base + extra), env={})
