"""The service on a flaky link: a board reset or a USB blip mid-session, dropped replies,
an unlock right after a link fault. Actions wait for the link to be ready and homed
again, then go on; a fault that was the link's clears itself."""

from __future__ import annotations

import asyncio
import json

from drivers.farmbot.codec import R_DONE
from edge.app.machine import AppState
from tests.app.conftest import Probe, local
from tests.app.test_app_mqtt import result, until

PLANTS = ("kale_1", "borage_1", "kale_2", "turnip_1")


def _doses(app) -> dict[str, float]:
    return {r["plant"]: r["dose_ml"] for r in app.journal.rows("doses")}


async def test_a_board_reset_mid_irrigation_loses_no_later_dose(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12))
    emulator = app.machinery.emulator
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    probe.command("irrigate", json.dumps({"dose_ml": 50}))
    await until(lambda: len(_doses(app)) == 1, timeout_s=30)
    emulator.reset()  # the board reboots: the link re-configures and re-homes
    done = await probe.wait_for("cmd/irrigate/result",
                                lambda m: m.json()["status"] in ("done", "failed"),
                                timeout_s=60)
    detail = done.json()["detail"]
    given = _doses(app)
    assert len(detail["watered"]) >= 3  # at most the dose in flight is not given
    assert set(given) == set(detail["watered"])
    rows = {r.plant: r for r in app.journal.actions(action=None) if r.plant in PLANTS}
    for plant in set(PLANTS) - set(given):  # the one the reset hit says what happened
        assert rows[plant].status in ("failed", "interrupted") and rows[plant].error
    assert app.machine.state == AppState.IDLE


async def test_a_usb_blip_mid_session_is_waited_out(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12))
    server = app.machinery.server
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    probe.command("irrigate", json.dumps({"dose_ml": 50}))
    await until(lambda: len(_doses(app)) == 1, timeout_s=30)
    server.unplug()
    await until(lambda: app.machinery.link.state.value == "connecting")
    await asyncio.sleep(0.5)  # the next plant's dose waits meanwhile
    await server.replug()
    done = await probe.wait_for("cmd/irrigate/result",
                                lambda m: m.json()["status"] in ("done", "failed"),
                                timeout_s=60)
    assert len(done.json()["detail"]["watered"]) >= 3
    assert app.machine.state == AppState.IDLE


async def test_a_link_fault_clears_itself_when_the_link_is_healthy(make_app,
                                                                   probe: Probe) -> None:
    app = await make_app(local(31, 12))
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    app.machinery.emulator.faults.stop_answering()
    probe.command("irrigate", json.dumps({"plants": ["kale_1"], "dose_ml": 50}))
    await until(lambda: app.machine.state == AppState.FAULT, timeout_s=60)
    state = app.state_doc()
    assert "link" in state["operator_needed"] and "cmd/unlock" in state["operator_needed"]
    app.machinery.emulator.faults.resume_answering()
    await until(lambda: app.machine.state == AppState.IDLE, timeout_s=60)
    probe.command("irrigate", json.dumps({"plants": ["kale_2"], "dose_ml": 50}))
    await probe.wait_for("cmd/irrigate/result", result("irrigate", "done"), timeout_s=60)
    assert "kale_2" in _doses(app)


async def test_dropped_replies_leave_the_next_session_able_to_run(make_app,
                                                                 probe: Probe) -> None:
    app = await make_app(local(31, 12))
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    app.machinery.emulator.faults.drop_reply(R_DONE, count=3)
    probe.command("irrigate", json.dumps({"plants": ["kale_1"], "dose_ml": 50}))
    await probe.wait_for("cmd/irrigate/result",
                         lambda m: m.json()["status"] in ("done", "failed"), timeout_s=60)
    await until(lambda: app.machine.state == AppState.IDLE, timeout_s=60)
    probe.command("irrigate", json.dumps({"plants": ["kale_2"], "dose_ml": 50}))
    await probe.wait_for("cmd/irrigate/result", result("irrigate", "done"), timeout_s=60)


async def test_unlock_right_after_a_link_fault_waits_for_the_link(make_app,
                                                                  probe: Probe) -> None:
    app = await make_app(local(31, 12))
    server = app.machinery.server
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    probe.command("estop")
    await until(lambda: app.machine.state == AppState.ESTOPPED)
    server.unplug()
    await until(lambda: app.machinery.link.state.value == "connecting")
    probe.command("unlock")
    await asyncio.sleep(0.3)
    await server.replug()
    await probe.wait_for("cmd/unlock/result", result("unlock", "done"), timeout_s=60)
    assert app.machine.state == AppState.IDLE


async def test_a_command_the_link_gave_up_on_is_tried_again(make_app) -> None:
    """A pin read the board takes far too long over: the link gives up on it (and e-stops
    the firmware itself); no water was given yet, so the dose is tried once more after the
    link is ready again, and given once."""
    app = await make_app(local(31, 12))
    emulator = app.machinery.emulator
    emulator.faults.slow_command("F42", 400.0)  # the mount's verification read
    outcome = await app.run_action(app.irrigate(31, ["kale_1"], 50.0, manual=True))
    assert outcome["watered"] == ["kale_1"] and not outcome["failed"]
    assert list(_doses(app)) == ["kale_1"]
    opened = [w for w in app.journal.rows("errors") if "gave up" in w["message"]
              or "no reply" in w["message"]]
    assert opened, "the give-up was recorded"
    assert app.machine.state == AppState.IDLE
