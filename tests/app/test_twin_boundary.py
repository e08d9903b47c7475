"""The service on a real machine never imports the digital twin (drivers.sim): only the
choice of the hardware does, when the configuration names the twin camera; the twin's
overhead camera grows its garden to the day it shoots."""

from __future__ import annotations

import datetime as dt
import json
import subprocess
import sys
from pathlib import Path

from edge.app.clock import SimClock
from edge.app.config import parse_config
from edge.app.schedule import GardenSchedule
from edge.app.twin import twin_overhead_camera, twin_world
from edge.garden.state import load_placement
from edge.garden.types import load_parameter_set

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = """
import asyncio, datetime as dt, json, sys
from edge.app.clock import SimClock
from edge.app.config import parse_config
from edge.app.service import build_app
import edge.cli  # every subcommand registered, as `polyprune run` has them

config = parse_config({
    "garden": {"cycle_start": dt.date(2026, 5, 1), "timezone": "UTC", "placement": "paper-16"},
    "mqtt": {"enabled": False},
    "hardware": {"farmbot": "emulator", "gpio": "mock", "time_scale": 100.0},
    "camera": {"source": "dir:%(images)s"},
    "perception": {"segmentation": "onnx", "model": "%(models)s/segmentation.onnx"},
    "service": {"data_dir": "%(data)s"},
}, "test", env={})

async def main():
    app = await build_app(config, clock=SimClock(
        dt.datetime(2026, 5, 3, 12, 0, tzinfo=dt.UTC), 0.0))
    await app.start()
    await app.stop("test over")

asyncio.run(main())
print(json.dumps(sorted(m for m in sys.modules if m.startswith("drivers.sim"))))
"""


def test_a_service_without_the_twin_camera_never_imports_the_twin(tmp_path: Path) -> None:
    (tmp_path / "images").mkdir()
    script = SCRIPT % {"images": tmp_path / "images", "models": ROOT / "models",
                       "data": tmp_path / "data"}
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout.splitlines()[-1]) == []


def _twin(tmp_path: Path, cycle: int = 1):
    """The service's twin garden of paper-16 in `cycle`, on day 2 of a 1 px/cm twin camera:
    its config, clock and world."""
    config = parse_config({"garden": {"cycle": cycle, "cycle_start": dt.date(2026, 5, 1),
                                      "timezone": "UTC", "placement": "paper-16"},
                           "camera": {"source": "twin", "twin_px_per_cm": 1.0,
                                      "px_per_cm": 1.0},
                           "service": {"data_dir": str(tmp_path)}}, "test", env={})
    clock = SimClock(dt.datetime(2026, 5, 3, 12, 0, tzinfo=dt.UTC), 0.0)
    world = twin_world(config, load_placement("paper-16"), load_parameter_set("calibrated"),
                       clock)
    return config, clock, world


def test_the_twin_camera_grows_the_garden_to_the_day_it_shoots(tmp_path: Path) -> None:
    config, clock, world = _twin(tmp_path)
    assert world.sim.day == 1  # grown by the protocol until the day before the service
    camera = twin_overhead_camera(world, GardenSchedule(config.garden, config.schedule), clock)
    clock.jump_to(dt.datetime(2026, 5, 6, 12, 0, tzinfo=dt.UTC))
    image, labels = camera.render()
    assert world.sim.day == 5 and image.shape[:2] == (150, 150) and labels is not None


def test_the_twin_garden_wears_looks_no_model_was_trained_on(tmp_path: Path) -> None:
    from drivers.sim import TWIN_LOOKS_SEEDS

    _, _, world = _twin(tmp_path, cycle=3)
    assert world.appearance.seed == 7_800_003 and world.appearance.seed in TWIN_LOOKS_SEEDS
