"""A first start that cannot hurt the machine: a real FarmBot (here the firmware emulator on a
pty, as a real board's port) whose positions are placeholders is never opened; a tool left
on the mount is named by the operator; an unreachable broker is said at once and at every
retry. Against a real mosquitto."""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import pytest

from drivers.farmbot.emulator import FirmwareEmulator
from drivers.farmbot.pty_server import PtyServer
from edge.app.config import AppConfig, MqttConfig
from edge.app.machine import AppState
from edge.app.mqtt import MqttBridge
from edge.app.service import build_app
from tests.app.conftest import Broker, Probe, SimClock, free_port, local, make_config
from tests.app.test_app_mqtt import until


def result(name: str, status: str):
    return lambda m: m.topic.endswith(f"cmd/{name}/result") and m.json()["status"] == status


async def test_a_machine_not_commissioned_is_never_opened(tmp_path: Path, broker: Broker,
                                                          probe: Probe) -> None:
    emulator = FirmwareEmulator(time_scale=100.0, reset_on_open=True)
    async with PtyServer(emulator, link_path=tmp_path / "ttyACM0") as server:
        while not emulator.booted:
            await asyncio.sleep(0.005)
        config = make_config(tmp_path / "data", broker.port, farmbot=f"serial://{server.path}")
        app = await build_app(config, clock=SimClock(local(31, 12), rate=0.0))
        await app.start()
        try:
            state = await probe.wait_for("/state", lambda m: m.json()["state"] ==
                                         "not-commissioned")
            doc = state.json()
            assert any(item.startswith("tools.halves.left") for item in
                       doc["missing_measurements"])
            assert any(item.startswith("tools.nozzle.flow_ml_per_s") for item in
                       doc["missing_measurements"])
            assert doc["operator_needed"].startswith("commission the machine")
            event = await probe.wait_for("/event", lambda m: m.json()["type"] ==
                                         "not commissioned")
            assert event.json()["missing"] == doc["missing_measurements"]
            for name in ("irrigate", "prune", "capture", "unlock"):
                probe.command(name, "{}")
                refused = await probe.wait_for(f"cmd/{name}/result", result(name, "refused"))
                assert "not commissioned" in refused.json()["reason"]
                assert "tools.halves.left" in refused.json()["reason"]
            probe.command("estop")
            await probe.wait_for("cmd/estop/result", result("estop", "done"))
            assert app.machine.state == AppState.NOT_COMMISSIONED
            # the port was never opened (an open would have reset the board), nothing sent
            assert emulator.boots == 1 and emulator.received == []
        finally:
            await app.stop("test over")


async def test_marked_measured_it_starts_and_homes(tmp_path: Path, broker: Broker,
                                                    probe: Probe) -> None:
    emulator = FirmwareEmulator(time_scale=100.0)
    async with PtyServer(emulator, link_path=tmp_path / "ttyACM0") as server:
        while not emulator.booted:
            await asyncio.sleep(0.005)
        placeholders = make_config(tmp_path / "data", broker.port,
                                   farmbot=f"serial://{server.path}")
        # the same configuration, every placeholder measured and marked so
        data = placeholders.model_dump(mode="json")
        data["tools"]["halves"]["left"]["measured"] = True
        data["tools"]["depth"]["calibration_measured"] = True
        data["tools"]["nozzle"]["flow_measured"] = True
        data["tools"]["nozzle"]["slot"]["measured"] = True
        for variant in data["tools"]["rotary"]["variants"].values():
            variant["slot"]["measured"] = True
        config = AppConfig.model_validate(data)
        app = await build_app(config, clock=SimClock(local(31, 12), rate=0.0),
                              link_overrides={"time_scale": 100.0, "command_timeout_s": 1.0})
        await app.start()
        try:
            await probe.wait_for("/state", lambda m: m.json()["state"] == "idle")
            assert app.state_doc()["missing_measurements"] == []
            assert emulator.config_ok and emulator.parameters[101] == 1  # the genesis preset
        finally:
            await app.stop("test over")


async def test_the_operator_names_a_tool_left_on_the_mount(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12))
    await probe.wait_for("/state", lambda m: m.json()["state"] == "idle")
    rack = app.machinery.rack_twin
    # someone put the Y rotary pruner on the mount by hand (or an e-stop stopped a mount)
    rack.on_utm, rack.in_slot["rotary_y"] = "rotary_y", False
    probe.command("irrigate", '{"plants": ["kale_1"]}')
    await probe.wait_for("cmd/irrigate/result", result("irrigate", "failed"))
    state = await probe.wait_for("/state", lambda m: m.json().get("tool") == "?")
    assert "already holds a tool" in state.json()["last_error"]
    assert "cmd/tool" in state.json()["operator_needed"]
    probe.command("tool", '{"mounted": null}')  # wrong: the pin sees a tool
    refused = await probe.wait_for("cmd/tool/result", result("tool", "failed"))
    assert "a tool is on the UTM" in refused.json()["reason"]
    probe.command("tool", '{"mounted": "rotary_y", "id": "t1"}')
    done = await probe.wait_for("cmd/tool/result", result("tool", "done"))
    assert done.json()["detail"] == {"mounted": "rotary_y"} and done.json()["id"] == "t1"
    state = await probe.wait_for("/state", lambda m: m.json().get("tool") == "rotary_y")
    assert state.json()["operator_needed"] is None
    probe.command("irrigate", '{"plants": ["kale_1"]}')
    await probe.wait_for("cmd/irrigate/result", result("irrigate", "done"), timeout_s=60)
    # the nozzle goes back to the rack at the end of the session
    await until(lambda: rack.events[-1] == "returned nozzle", timeout_s=30)
    assert rack.events[-3:] == ["returned rotary_y", "mounted nozzle", "returned nozzle"]
    assert app.machinery.tool_on_mount() is None
    probe.command("tool", '{}')
    bad = await probe.wait_for("cmd/tool/result", result("tool", "error"))
    assert "mounted" in bad.json()["reason"]


async def test_an_unreachable_broker_is_said_at_once_and_at_every_retry(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.ERROR, logger="edge.app.mqtt")
    port = free_port()  # nothing listens there
    bridge = MqttBridge(MqttConfig(host="127.0.0.1", port=port, reconnect_min_s=0.1,
                                   reconnect_max_s=0.2), "g", asyncio.get_running_loop(),
                        lambda name, payload: None)
    bridge.start()
    try:
        for _ in range(500):
            if bridge.failed_attempts >= 3:
                break
            await asyncio.sleep(0.01)
    finally:
        await asyncio.to_thread(bridge.stop)
    said = [r.getMessage() for r in caplog.records if "cannot be reached" in r.getMessage()]
    assert len(said) >= 3
    assert said[0].startswith(f"MQTT broker 127.0.0.1:{port} cannot be reached (attempt 1)")


async def test_a_stop_puts_the_tool_back_in_its_rack(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12))
    rack = app.machinery.rack_twin
    await probe.wait_for("/state", lambda m: m.json()["state"] == "idle")
    probe.command("irrigate", '{}')
    await until(lambda: len(app.journal.rows("doses")) == 1, timeout_s=30)
    assert app.machinery.tool_on_mount() == "nozzle"
    await app.stop("test: SIGTERM mid-session")
    assert rack.events[-1] == "returned nozzle" and rack.on_utm is None
    assert app.machinery.tool_on_mount() is None


async def test_a_stop_in_the_middle_of_a_mount_puts_the_tool_back(make_app,
                                                                 probe: Probe) -> None:
    """SIGTERM while the nozzle slides out of its slot: the mount is cut short, so which
    tool is on the UTM is settled with the pin, and it goes back before the service ends."""
    app = await make_app(local(31, 12))
    rack, emulator = app.machinery.rack_twin, app.machinery.emulator
    await probe.wait_for("/state", lambda m: m.json()["state"] == "idle")
    probe.command("irrigate", '{}')
    await until(lambda: any(line.startswith("G00 X80 Y100 Z-60")
                            for line in emulator.received), timeout_s=30)
    await app.stop("test: SIGTERM mid-mount")
    assert rack.on_utm is None and rack.in_slot["nozzle"]
    assert app.machinery.tool_on_mount() is None
    assert app.state_doc()["operator_needed"] is None


async def test_a_restart_returns_the_tool_the_journal_mounted(tmp_path: Path, broker: Broker,
                                                             probe: Probe) -> None:
    from edge.app.journal import Journal

    config = make_config(tmp_path / "data", broker.port)
    with Journal(config.journal_path) as journal:  # the last run was killed mid-session
        journal.record_mount(1, "mounting", "rotary_y")
        journal.record_mount(1, "mounted", "rotary_y")
    app = await build_app(config, clock=SimClock(local(31, 12), rate=0.0))
    rack = app.machinery.rack_twin
    rack.on_utm, rack.in_slot["rotary_y"] = "rotary_y", False  # as the killed run left it
    await app.machinery.tools.prepare()  # what the hardware's start finds: a tool, unnamed
    assert app.machinery.tool_on_mount() == "?"
    try:
        await app.start()
        await until(lambda: rack.on_utm is None, timeout_s=30)
        assert rack.events[-1] == "returned rotary_y" and rack.in_slot["rotary_y"]
        await until(lambda: not app.busy)
        assert app.machine.state == AppState.IDLE and app.state_doc()["operator_needed"] is None
        assert app.journal.last_mount() == ("unmounted", "rotary_y")
    finally:
        await app.stop("test over")


async def test_an_estop_during_the_start_holds(tmp_path: Path, broker: Broker) -> None:
    config = make_config(tmp_path / "data", broker.port)
    app = await build_app(config, clock=SimClock(local(31, 12), rate=0.0))
    restore = app.tool_keeper.restore

    async def estop_then_restore() -> str | None:  # a retained e-stop at the first subscription
        app.estop("cmd/estop (retained)")
        return await restore()

    app.tool_keeper.restore = estop_then_restore  # type: ignore[method-assign]
    try:
        await app.start()
        assert app.machine.state == AppState.ESTOPPED  # not undone by "hardware up"
        assert app.machinery.link.estop_latched
        assert (await app.unlock())["ok"] and app.machine.state == AppState.IDLE
    finally:
        await app.stop("test over")
