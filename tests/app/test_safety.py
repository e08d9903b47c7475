"""Safety around the running service: a stop during a cut drives everything safe, a stuck
worker is noticed (and the systemd watchdog no longer fed), `polyprune run` refuses a bad
configuration."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest

from drivers.farmbot.pins import PinWrite
from edge.app.machine import AppState
from edge.cli import main
from tests.app.conftest import Probe, local
from tests.app.test_app_mqtt import MOTOR_PIN, until


async def test_stop_during_a_cut_turns_the_blade_off_and_raises_the_tool(
        make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12, 5), cut_speed_pct=5.0)
    emulator = app.machinery.emulator
    writes: list[PinWrite] = []
    emulator.pins.on_write(MOTOR_PIN, writes.append)
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    probe.command("prune", '{"plant": "kale_1"}')
    await until(lambda: any(w.value == 1 for w in writes), timeout_s=30)
    await asyncio.sleep(0.2)  # the blade spins and goes down into the canopy
    mark = probe.mark()
    await app.stop("test: SIGTERM")
    assert writes[-1].value == 0  # blade off
    assert emulator.position_mm[2] == app.config.hardware.z_safe_mm  # tool up
    assert app.journal.closed
    await probe.wait_for("/availability", lambda m: m.payload == b"offline", after=mark)
    assert app.machine.state == AppState.STOPPING


async def test_a_stuck_worker_is_reported_and_the_watchdog_starves(make_app,
                                                                   probe: Probe) -> None:
    app = await make_app(local(31, 12, 5))
    pings: list[str] = []
    app.notify = pings.append
    service = app.config.service.model_copy(update={"worker_stuck_s": 0.3})
    app.config = app.config.model_copy(update={"service": service})
    await until(lambda: "WATCHDOG=1" in pings)
    job = asyncio.ensure_future(app.worker.run("a hung model", time.sleep, 1.5))
    err = await probe.wait_for("/event", lambda m: m.json()["type"] == "error"
                               and m.json()["source"] == "worker")
    assert "a hung model" in err.json()["message"] and "stuck" in err.json()["message"]
    assert not app.healthy
    pings.clear()
    await asyncio.sleep(0.5)
    assert pings == []  # systemd's watchdog will restart a service whose worker hangs
    await job
    await until(lambda: "WATCHDOG=1" in pings)
    assert app.healthy


def test_run_refuses_a_bad_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[garden]\ncycle_start = 2026-05-01\n[hardware]\ngpio = \"pigpio\"\n")
    assert main(["run", "--config", str(bad)]) == 2
    assert "hardware.gpio: Input should be 'lgpio' or 'mock'" in capsys.readouterr().err
