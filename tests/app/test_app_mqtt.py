"""The application against a real mosquitto, the firmware emulator on a pty and the twin:
commands and replies, malformed commands, availability, discovery, pause / resume / e-stop
during a prune, a broker restart mid-cycle, a corrupt image, missed days, GPIO mock pins."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

from drivers.camera import DirectorySource
from drivers.farmbot.pins import PinWrite
from edge.app.machine import AppState
from tests.app.conftest import GARDEN, Broker, Probe, local

MOTOR_PIN = 48  # the rotary pruner's relay (drivers.tools default)


def result(name: str, status: str):
    return lambda m: m.topic.endswith(f"cmd/{name}/result") and m.json()["status"] == status


async def until(condition, timeout_s: float = 20.0) -> None:
    """Wait (async) until `condition()` is true."""
    for _ in range(int(timeout_s / 0.02)):
        if condition():
            return
        await asyncio.sleep(0.02)
    raise AssertionError("condition not met in time")


async def test_online_state_discovery_and_ha_restart(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12))
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    state = await probe.wait_for("/state", lambda m: m.json()["state"] == "idle")
    doc = state.json()
    assert doc["cycle_day"] == 31 and doc["gantry_mm"] is not None
    topic = f"homeassistant/device/polyprune_{GARDEN}/config"
    disc = await probe.wait_for(topic)
    cmps = disc.json()["cmps"]
    assert cmps["cmd_estop"]["cmd_t"] == f"polyprune/{GARDEN}/cmd/estop"
    assert disc.json()["avty_t"] == f"polyprune/{GARDEN}/availability"
    mark = probe.mark()
    assert probe.client is not None
    probe.client.publish("homeassistant/status", "online", qos=1)
    await probe.wait_for(topic, after=mark)
    assert app.machine.state == AppState.IDLE


async def test_capture_command_and_malformed_commands(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12))
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    probe.command("capture", '{"id": "c1"}')
    accepted = await probe.wait_for("cmd/capture/result", result("capture", "accepted"))
    assert accepted.json()["id"] == "c1"
    await probe.wait_for("cmd/capture/result", result("capture", "done"))
    images = app.journal.rows("images")
    assert images[-1]["status"] == "ok" and Path(images[-1]["path"]).is_file()

    probe.command("prune", b"{not json")
    bad = await probe.wait_for("cmd/prune/result", result("prune", "error"))
    assert "not JSON" in bad.json()["reason"]
    probe.command("irrigate", '{"dose_ml": -5}')
    bad = await probe.wait_for("cmd/irrigate/result", result("irrigate", "error"))
    assert "dose_ml" in bad.json()["reason"]
    probe.command("pause", '{"force": true}')
    bad = await probe.wait_for("cmd/pause/result", result("pause", "error"))
    assert "force" in bad.json()["reason"]
    probe.command("prune", '{"plant": "no_such_plant"}')
    bad = await probe.wait_for("cmd/prune/result", lambda m: "no_such_plant" in m.json()
                               .get("reason", ""))
    assert bad.json()["status"] == "error"
    probe.command("resume")
    refused = await probe.wait_for("cmd/resume/result", result("resume", "refused"))
    assert refused.json()["reason"] == "cannot resume while idle: not paused"
    assert app.machine.state == AppState.IDLE  # nothing of this disturbed the service


async def test_refused_while_estopped_then_unlock(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12))
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    probe.command("estop", b"{garbled")  # a malformed e-stop still stops
    done = await probe.wait_for("cmd/estop/result", result("estop", "done"))
    assert "payload ignored" in done.json()["reason"]
    assert app.machine.state == AppState.ESTOPPED
    # the E went out before the result; the emulator reads it off the wire a moment later
    await until(lambda: app.machinery.emulator.estopped, timeout_s=5.0)
    probe.command("prune", "{}")
    refused = await probe.wait_for("cmd/prune/result", result("prune", "refused"))
    assert refused.json()["reason"] == "cannot trigger prune while e-stopped: unlock first"
    probe.command("unlock")
    await probe.wait_for("cmd/unlock/result", result("unlock", "done"))
    assert app.machine.state == AppState.IDLE and not app.machinery.emulator.estopped
    await probe.wait_for("/state", lambda m: m.json()["state"] == "idle")


async def test_estop_during_a_prune(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12, 5), cut_speed_pct=10.0)
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    emulator = app.machinery.emulator
    assert probe.client is not None

    def on_motor(write: PinWrite) -> None:  # the blade spins: send the e-stop over MQTT
        if write.value == 1 and not app.machinery.emulator.estopped:
            probe.client.publish(f"polyprune/{GARDEN}/cmd/estop", b"", qos=1)

    emulator.pins.on_write(MOTOR_PIN, on_motor)
    probe.command("prune", '{"plant": "kale_1", "rate": 0.2}')
    await probe.wait_for("cmd/estop/result", result("estop", "done"), timeout_s=30)
    failed = await probe.wait_for("cmd/prune/result", result("prune", "failed"))
    assert failed.json()["reason"] == "cancelled"
    assert app.machine.state == AppState.ESTOPPED and emulator.estopped
    rows = app.journal.actions(day=31)
    assert [r.status for r in rows] == ["cancelled"] and rows[0].error == "e-stopped"
    assert app.journal.rows("prunes") == []
    probe.command("unlock")
    await probe.wait_for("cmd/unlock/result", result("unlock", "done"))
    assert app.machine.state == AppState.IDLE


async def test_pause_and_resume_during_a_prune(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12, 5), cut_speed_pct=10.0)
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    emulator = app.machinery.emulator
    writes: list[PinWrite] = []
    assert probe.client is not None

    paused: list[bool] = []

    def stopped(_position: tuple[float, float, float]) -> None:
        if writes and writes[-1].value == 1 and not paused:
            # the blade spins and the fast approach is over: the tool goes down into the
            # canopy at the cut speed (about 0.3 s here) once the firmware has reported
            # the approach done: pause in the middle of it
            paused.append(True)
            asyncio.get_running_loop().call_later(
                0.1, probe.client.publish, f"polyprune/{GARDEN}/cmd/pause", b"", 1)

    emulator.pins.on_write(MOTOR_PIN, writes.append)
    emulator.on_motion_end(stopped)
    probe.command("prune", '{"plant": "kale_1", "rate": 0.2}')
    await probe.wait_for("cmd/pause/result", result("pause", "done"), timeout_s=30)
    await until(lambda: any(r.status == "cancelled" for r in app.journal.actions(day=31)))
    assert app.machine.state == AppState.PAUSED
    assert writes[-1].value == 0  # the blade stopped when the step was aborted
    assert emulator.position_mm[2] == app.config.hardware.z_safe_mm  # tool raised
    probe.command("prune", "{}")
    refused = await probe.wait_for("cmd/prune/result", result("prune", "refused"))
    assert "paused" in refused.json()["reason"]
    probe.command("resume")
    done = await probe.wait_for("cmd/prune/result", result("prune", "done"), timeout_s=30)
    assert done.json()["detail"]["pruned"] == ["kale_1"]
    rows = app.journal.actions(day=31)
    assert [r.status for r in rows] == ["done"]
    assert [p["outcome"] for p in app.journal.rows("prunes")] == ["done"]
    # the blade was going through the canopy when the pause stopped it: without an
    # on-board camera to check, the leaf is not cut again blindly
    assert rows[0].result["cut_made"] == "maybe" and rows[0].result["resumed"]
    assert sum(w.value == 1 for w in writes) == 1 and writes[-1].value == 0  # no re-cut
    steps = [(r["step"], r["phase"]) for r in app.journal.cut_steps(rows[0].key)]
    assert steps[0] == ("cut point", "start") and ("lower", "start") in steps
    pruned = await probe.wait_for("/event", lambda m: m.json()["type"] == "pruned")
    assert pruned.json()["plant"] == "kale_1"


async def test_broker_restart_mid_cycle(make_app, probe: Probe, broker: Broker) -> None:
    app = await make_app(local(31, 8, 58))
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    broker.stop()
    await until(lambda: not app.mqtt.connected.is_set())
    app.clock.jump_to(local(31, 9, 0))  # irrigation runs while the broker is down
    await until(lambda: len(app.journal.rows("doses")) == 4, timeout_s=30)
    mark = probe.mark()
    broker.start()
    await probe.wait_for("/availability", lambda m: m.payload == b"online", after=mark,
                         timeout_s=20)
    for plant in ("kale_1", "borage_1", "kale_2", "turnip_1"):
        await probe.wait_for("/event", lambda m, p=plant: m.json()["type"] == "irrigated"
                             and m.json()["plant"] == p, after=mark)
    state = await probe.wait_for("/state", after=mark)
    assert state.json()["cycle_day"] == 31
    # the session ends once the nozzle is back in the rack
    await until(lambda: app.journal.task_status(1, "irrigate@31") == "done", timeout_s=30)
    assert sum(r["dose_ml"] for r in app.journal.rows("doses")) == 800.0


async def test_corrupt_and_stale_images_fail_the_estimation(make_app, probe: Probe,
                                                            tmp_path: Path) -> None:
    app = await make_app(local(31, 18, 59))
    uploads = tmp_path / "uploads"
    uploads.mkdir()
    (uploads / "cam_1900.jpg").write_bytes(b"\xff\xd8\xff\xe0 this is not a picture")
    app.sensing.camera = DirectorySource(uploads, settle_s=0.0)
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    app.clock.jump_to(local(31, 19, 0))
    await until(lambda: app.journal.task_status(1, "estimate@31") == "failed")
    err = await probe.wait_for("/event", lambda m: m.json()["type"] == "estimation failed")
    assert "corrupt image" in err.json()["reason"]
    refused = [r for r in app.journal.rows("images") if r["status"] == "refused"]
    assert refused and "corrupt image" in refused[-1]["reason"]
    assert app.journal.rows("states") == []  # no state made up from an old image
    assert app.machine.state == AppState.IDLE
    state = await probe.wait_for("/state", lambda m: "corrupt" in (m.json()["last_error"] or "")
                                 and m.json()["state"] == "idle")
    assert state.json()["last_error"].startswith("camera: ")


async def test_days_missed_while_off_are_recorded(make_app, probe: Probe) -> None:
    app = await make_app(local(2, 12))
    missed = {r["key"]: r["reason"] for r in app.journal.missed_tasks(1)}
    assert set(missed) == {"irrigate@0", "estimate@0", "irrigate@1", "estimate@1",
                           "irrigate@2"}
    assert all(reason == "the service was not running" for reason in missed.values())
    await probe.wait_for("/event", lambda m: m.json()["type"] == "missed"
                         and m.json()["task"] == "irrigate@2")
    assert app.journal.rows("doses") == []  # nothing re-run silently


async def test_valve_on_a_gpio_mock_pin(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12), extra="[tools.nozzle.valve]\nkind = \"gpio\"\npin = 17")
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    pin = app.machinery.tools.pin_factory.pin(17)
    probe.command("irrigate", json.dumps({"plants": ["kale_1"], "dose_ml": 100}))
    done = await probe.wait_for("cmd/irrigate/result", result("irrigate", "done"))
    assert done.json()["detail"]["watered"] == ["kale_1"]
    assert [s.state for s in pin.states] == [False, True, False]
    assert app.journal.rows("doses")[0]["dose_ml"] == 100.0


async def test_home_assistants_session_button_waits_for_confirm(make_app, probe: Probe
                                                                ) -> None:
    """The discovery's buttons, pressed as Home Assistant sends them: the session waits,
    the state says so, Confirm starts it."""
    app = await make_app(local(31, 12))
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    cmps = app.mqtt.discovery()[1]["cmps"]
    probe.command("irrigate", cmps["cmd_irrigate"]["pl_prs"])
    await probe.wait_for("cmd/irrigate/result", result("irrigate", "waiting"))
    waiting = await probe.wait_for("/state", lambda m: m.json()["awaiting_confirmation"])
    assert waiting.json()["awaiting_confirmation"]["command"] == "irrigate"
    assert app.journal.rows("doses") == []
    probe.command("confirm", cmps["cmd_confirm"]["pl_prs"])
    await probe.wait_for("cmd/confirm/result", result("confirm", "done"))
    await probe.wait_for("cmd/irrigate/result", result("irrigate", "done"), timeout_s=30)
    assert len(app.journal.rows("doses")) == 4
    assert app.state_doc()["awaiting_confirmation"] is None


async def test_a_scheduled_task_waits_for_a_commanded_one(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 8, 59))
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    probe.command("irrigate", json.dumps({"dose_ml": 50}))
    await probe.wait_for("cmd/irrigate/result", result("irrigate", "accepted"))
    await until(lambda: app.machine.state == AppState.IRRIGATING)
    app.clock.jump_to(local(31, 9, 0))  # the daily irrigation falls due while busy
    await probe.wait_for("cmd/irrigate/result", result("irrigate", "done"), timeout_s=30)
    await until(lambda: app.journal.task_status(1, "irrigate@31") == "done", timeout_s=30)
    doses = sorted((r["plant"], r["dose_ml"]) for r in app.journal.rows("doses"))
    assert [d for d in doses if d[1] == 50.0] == [(p, 50.0) for p in sorted(
        ("kale_1", "borage_1", "kale_2", "turnip_1"))]
    assert len([d for d in doses if d[1] == 200.0]) == 4


async def test_days_run_through_on_an_auto_advancing_clock(make_app, probe: Probe) -> None:
    app = await make_app(local(29, 23, 30), auto_advance=True)
    await until(lambda: app.journal.task_status(1, "prune@30") == "done"
                and app.journal.task_status(1, "estimate@31") == "done", timeout_s=60)
    # the clock runs on: look at days 30 and 31 only
    doses = [d for d in app.journal.rows("doses") if d["day"] in (30, 31)]
    assert sorted({d["day"] for d in doses}) == [30, 31] and len(doses) == 8
    assert [s["day"] for s in app.journal.rows("states")][:2] == [30, 31]
    done = [p for p in app.journal.rows("prunes") if p["outcome"] == "done"]
    assert done and {p["day"] for p in done} == {30}
    summary = await probe.wait_for("/event", lambda m: m.json()["type"] == "day summary"
                                   and m.json()["day"] == 30)
    assert summary.json()["water_ml"] == 800.0 and summary.json()["prunes"] == len(done)


async def test_only_the_step_a_pause_aborted_is_taken_for_a_pause(make_app) -> None:
    """A tool sequence that fails on its own while the garden is paused (a dose, which a
    pause lets finish) is a failure, not a pause: it is journaled as what happened."""
    from drivers.farmbot.errors import LinkLost
    from edge.app.context import Paused

    app = await make_app(local(31, 12, 5))
    await until(lambda: app.machine.state == AppState.IDLE)

    async def fails() -> None:
        raise LinkLost("the USB cable came out")

    app.machine.to(AppState.IRRIGATING, "test: a dose")
    app.pause()
    with pytest.raises(LinkLost):
        await app.tool_step(fails())

    async def aborted() -> None:
        app._aborted_step = app._step  # what pause() records when it aborts a cut's move
        raise LinkLost("move aborted (@)")

    with pytest.raises(Paused):
        await app.tool_step(aborted())
    assert app._aborted_step is None
    app.resume()
    app.machine.to(AppState.IDLE, "test over")
