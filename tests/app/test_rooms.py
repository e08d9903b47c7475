"""Each room of the service on its own: the worker, the journal's thread, the reporter, the
command handler, the operator's desk, sensing, irrigation, the prune session and the
schedule runner, each against a small garden context (a real journal, a simulated clock,
fakes for the machine and the cameras) instead of the whole GardenApp."""

from __future__ import annotations

import asyncio
import datetime as dt
import threading
from collections.abc import Awaitable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from drivers.camera import Capture
from edge.app.clock import SimClock
from edge.app.command_handler import CommandHandler
from edge.app.commands import CorrectCommand
from edge.app.irrigation import IrrigationJob
from edge.app.journal import Journal, action_key
from edge.app.journal_thread import JournalThread
from edge.app.machine import AppState
from edge.app.operator import OperatorDesk
from edge.app.planner import PlannedPrune
from edge.app.prune_session import PruneSession
from edge.app.schedule_runner import ScheduleRunner
from edge.app.sensing import SensingJob
from edge.app.worker import Worker
from edge.garden.state import GardenState
from tests.app.rooms import START, FakeCamera, Garden

# -- worker, journal thread, reporter ---------------------------------------------------------


async def test_the_worker_runs_off_the_loop_and_says_what_runs() -> None:
    worker = Worker()
    started, release = threading.Event(), threading.Event()

    def job() -> str:
        started.set()
        release.wait(5)
        return threading.current_thread().name

    running = asyncio.ensure_future(worker.run("a model", job))
    await asyncio.to_thread(started.wait, 5)
    busy = worker.busy_for_s()
    assert busy is not None and busy[0] == "a model"
    release.set()
    assert (await running).startswith("pp-worker")
    assert worker.busy_for_s() is None
    worker.close()


async def test_the_journal_thread_keeps_the_order_and_closes_last(tmp_path: Path) -> None:
    journal = Journal(tmp_path / "j.sqlite")
    thread = JournalThread(journal)
    for n in range(5):
        thread.soon(journal.record_error, "test", f"message {n}", 1, n)
    rows = await thread.run(journal.rows, "errors")
    assert [r["message"] for r in rows] == [f"message {n}" for n in range(5)]
    await thread.close()
    assert journal.closed
    thread.soon(journal.record_error, "test", "after", 1, 0)  # dropped, no error


async def test_the_reporter_tells_listeners_journals_errors_and_republishes(
    garden: Garden,
) -> None:
    published: list[dict[str, Any]] = []
    states: list[str] = []
    garden.report.publish_event = published.append
    garden.report.publish_state = lambda: states.append("state")
    garden.report.event("captured", day=3)
    garden.report.error("camera", "no image", 3)
    await garden.journal_thread.run(lambda: None)
    assert [e["type"] for e in published] == ["captured", "error"]
    assert published[0]["cycle"] == 1 and published[0]["at"] == START.isoformat()
    assert garden.report.status.last_error == "camera: no image"
    assert [r["message"] for r in garden.journal.rows("errors")] == ["no image"]
    garden.report.set_action("irrigating", "kale_1")
    assert states == ["state", "state"]


# -- commands and the operator ------------------------------------------------------------------


class Target:
    """What the commands act on, recorded."""

    def __init__(self, garden: Garden) -> None:
        self.machine = garden.machine
        self.operator = OperatorDesk(garden)
        self.calls: list[str] = []
        self.busy = False
        self.action_name = None

    def plant_ids(self) -> set[str]:
        return {"kale_1"}

    def estop(self, reason: str) -> None:
        self.calls.append("estop")

    def pause(self) -> None:
        self.calls.append("pause")

    def resume(self) -> None:
        self.calls.append("resume")

    async def unlock(self) -> dict[str, Any]:
        return {"ok": True}

    def commanded(self, action: Any) -> Awaitable[Any]:
        return action(7)

    async def capture_action(self, day: int) -> dict[str, Any]:
        return {"ok": False, "reason": "no camera"}

    async def irrigate(self, day: int, plants: Any = None, dose_ml: Any = None, *,
                       manual: bool = False) -> dict[str, Any]:
        self.calls.append(f"irrigate {day} {plants} {dose_ml}")
        return {"ok": True}

    async def prune_session(self, day: int, **kwargs: Any) -> dict[str, Any]:
        return {"ok": True}

    async def name_tool(self, mounted: str | None) -> dict[str, Any]:
        return {"mounted": mounted}


async def test_commands_are_validated_refused_or_dispatched(garden: Garden) -> None:
    target = Target(garden)
    replies: list[tuple[str, dict[str, Any]]] = []
    handler = CommandHandler(target, lambda name, doc: replies.append((name, doc)))
    handler.handle("estop", b"{bad")  # stopped first, then told the payload was bad
    assert target.calls == ["estop"]
    assert replies[-1][1]["status"] == "done" and "payload ignored" in replies[-1][1]["reason"]
    handler.handle("irrigate", b'{"plants": ["nope"]}')
    assert replies[-1][1] == {"command": "irrigate", "status": "error",
                              "reason": "unknown plants: ['nope']"}
    handler.handle("resume", b"")
    assert replies[-1][1]["status"] == "refused"
    handler.handle("irrigate", b'{"plants": ["kale_1"], "dose_ml": 50, "id": "i1"}')
    assert replies[-1][1] == {"command": "irrigate", "id": "i1", "status": "accepted"}
    await asyncio.sleep(0.01)
    assert replies[-1][1]["status"] == "done" and target.calls[-1] == "irrigate 7 ['kale_1'] 50.0"
    handler.handle("capture", b"")
    await asyncio.sleep(0.01)
    assert replies[-1][1]["status"] == "failed" and replies[-1][1]["reason"] == "no camera"
    target.busy = True
    handler.handle("prune", b"{}")
    assert replies[-1][1]["status"] == "refused" and "still running" in replies[-1][1]["reason"]
    target.busy = False
    handler.handle("irrigate", b"{}", retained=True)  # the broker's old copy: not acted on
    assert replies[-1][1]["status"] == "refused" and "retained" in replies[-1][1]["reason"]
    handler.handle("estop", b"", retained=True)  # stops all the same, and says why
    assert target.calls[-1] == "estop" and "retained" in replies[-1][1]["reason"]
    handler.handle("correct", b'{"plant": "kale_1", "skip": true}')
    assert replies[-1][1]["status"] == "refused"  # nothing waits for a correction


async def test_a_session_sent_to_be_confirmed_waits_for_confirm(garden: Garden) -> None:
    target = Target(garden)
    replies: list[tuple[str, dict[str, Any]]] = []
    awaiting: list[dict[str, Any] | None] = []
    handler = CommandHandler(target, lambda name, doc: replies.append((name, doc)),
                             awaiting=awaiting.append, confirm_window_s=0.2)
    handler.handle("confirm", b"")  # nothing waits
    assert replies[-1][1]["status"] == "refused" and "nothing waits" in replies[-1][1]["reason"]
    handler.handle("irrigate", b'{"plants": ["kale_1"], "confirm": true, "id": "w1"}')
    assert replies[-1] == ("irrigate", {"command": "irrigate", "id": "w1", "status": "waiting",
                                        "reason": replies[-1][1]["reason"]})
    assert "cmd/confirm" in replies[-1][1]["reason"] and awaiting[-1]["command"] == "irrigate"
    await asyncio.sleep(0.01)
    assert target.calls == []  # nothing started yet
    handler.handle("confirm", b"")
    assert ("confirm", {"command": "confirm", "status": "done",
                        "detail": {"confirmed": "irrigate"}}) in replies
    await asyncio.sleep(0.01)
    assert target.calls == ["irrigate 7 ['kale_1'] None"] and awaiting[-1] is None
    assert replies[-1][1]["status"] == "done" and replies[-1][1]["id"] == "w1"
    # an e-stop drops the waiting one; so does the window's end
    handler.handle("prune", b'{"confirm": true}')
    handler.handle("estop", b"")
    handler.handle("confirm", b"")
    assert replies[-1][1]["status"] == "refused" and awaiting[-1] is None
    handler.handle("prune", b'{"confirm": true}')
    await asyncio.sleep(0.3)
    assert awaiting[-1] is None  # the state says nothing waits any more
    handler.handle("confirm", b"")
    assert replies[-1][1]["status"] == "refused"


async def test_the_operator_answers_a_waiting_cut_or_it_times_out(garden: Garden) -> None:
    desk = OperatorDesk(garden)
    cut = PlannedPrune("kale_1", (30.0, 30.0), 10.0, (38.0, 30.0), 0.15, "test")
    waiting = asyncio.ensure_future(desk.wait_for_correction(31, cut, "no match"))
    await asyncio.sleep(0)
    assert desk.waiting() == ["kale_1"]
    outside = desk.correct(CorrectCommand(plant="kale_1", point_cm=(500.0, 1.0)))
    assert outside["status"] == "error" and "outside the bed" in outside["reason"]
    done = desk.correct(CorrectCommand(plant="kale_1", point_cm=(36.0, 31.0), id="c"))
    assert done["status"] == "done" and done["detail"]["point_cm"] == [36.0, 31.0]
    assert await waiting == (36.0, 31.0) and desk.waiting() == []
    timing_out = asyncio.ensure_future(desk.wait_for_correction(31, cut, "no match"))
    await asyncio.sleep(0)
    garden.clock.jump_to(START + dt.timedelta(seconds=garden.config.perception
                                              .operator_timeout_s + 1))
    assert await timing_out is None
    assert garden.types() == ["operator needed", "operator needed", "operator timeout"]


# -- sensing, irrigation, pruning ---------------------------------------------------------------


@dataclass
class FakeEstimate:
    state: GardenState
    tracker_output: dict[str, Any]
    metrics: Any
    labels: np.ndarray | None


class FakeEstimator:
    def __init__(self, state: GardenState) -> None:
        self.state = state

    def estimate(self, capture: Capture, day: int) -> FakeEstimate:
        metrics = type("M", (), {"coverage": 0.5, "diversity": 0.9, "normalised": {}})()
        return FakeEstimate(self.state, {"day": day}, metrics, np.zeros((4, 4), np.uint8))

    def restore(self, state: GardenState) -> None:
        return None


async def test_sensing_archives_journals_and_reuses_the_hours_capture(garden: Garden) -> None:
    state = GardenState.initial(garden.placement)
    camera = FakeCamera(np.zeros((30, 30, 3), np.uint8))
    job = SensingJob(garden, camera, FakeEstimator(state))  # type: ignore[arg-type]
    assert await job.capture(3) is not None
    estimated = await job.estimate(3)
    assert estimated is state and camera.shots == 1  # the capture of the hour was reused
    images = garden.journal.rows("images")
    assert images[0]["status"] == "ok" and Path(images[0]["path"]).is_file()
    assert garden.journal.latest_state(1)[0] == 3
    assert job.sensing is not None and job.sensing.day == 3
    assert garden.report.status.last_metrics == {"day": 3, "coverage": 0.5, "diversity": 0.9,
                                                 "normalised": {}}
    camera.image = None
    assert await job.capture(4) is None
    assert garden.journal.rows("images")[-1]["status"] == "refused"
    assert garden.report.status.last_error == "camera: the camera is off"


async def test_irrigation_journals_each_dose_and_never_gives_one_twice(garden: Garden) -> None:
    job = IrrigationJob(garden)
    garden.machinery.fail_on = {"kale_1"}
    first = await job.irrigate(2, ["kale_1", "kale_2"], 150.0)
    assert first["ok"] is False and first["failed"] == ["kale_1"]
    assert first["watered"] == ["kale_2"] and garden.machinery.doses == [("kale_2", 150.0)]
    garden.machinery.fail_on = set()
    garden.machine.to(AppState.IDLE, "test")
    again = await job.irrigate(2, ["kale_1", "kale_2"], 150.0)
    assert again["watered"] == ["kale_1"] and again["skipped"] == ["kale_2"]
    doses = garden.journal.rows("doses")
    assert sorted(r["plant"] for r in doses) == ["kale_1", "kale_2"]


async def test_a_prune_session_goes_on_with_its_planned_cuts_and_skips_done_ones(
    garden: Garden,
) -> None:
    cuts = [PlannedPrune(p, (30.0 + n, 30.0), 10.0, (38.0 + n, 30.0), 0.15, "planned")
            for n, p in enumerate(("kale_1", "kale_2"))]
    for cut in cuts:
        key = action_key(1, 31, cut.plant, "prune")
        garden.journal.plan(key, 1, 31, cut.plant, "prune", {**cut.to_dict(), "tool": "rotary"})
    done_key = action_key(1, 31, "kale_1", "prune")
    garden.journal.start(done_key)
    garden.journal.finish(done_key, "done", {})
    sensing = SensingJob(garden, FakeCamera(None), None)  # type: ignore[arg-type]
    session = PruneSession(garden, sensing, OperatorDesk(garden))
    result = await session.run(31)
    assert result == {"ok": True, "day": 31, "pruned": ["kale_2"], "failed": [],
                      "skipped": ["kale_1"], "not_cut": []}
    assert garden.machinery.cuts == [((31.0, 30.0), (39.0, 30.0), "rotary")]
    assert garden.journal.rows("prunes")[-1]["outcome"] == "done"
    assert "pruned" in garden.types()


async def test_a_prune_session_makes_each_of_a_plants_cuts_under_its_own_key(
    garden: Garden,
) -> None:
    """A plant the policy named twice has two planned cuts: both are made, and a resumed
    session finds each by its own key (the second's plant part is `kale_1#2`)."""
    cuts = [PlannedPrune("kale_1", (30.0, 30.0), 20.0, point, 0.15, "planned", n)
            for n, point in enumerate(((38.0, 30.0), (30.0, 40.0)), 1)]
    assert [c.key_plant for c in cuts] == ["kale_1", "kale_1#2"]
    for cut in cuts:
        assert PlannedPrune.from_dict(cut.to_dict()) == cut
        garden.journal.plan(action_key(1, 31, cut.key_plant, "prune"), 1, 31, cut.plant,
                            "prune", {**cut.to_dict(), "tool": "rotary"})
    sensing = SensingJob(garden, FakeCamera(None), None)  # type: ignore[arg-type]
    result = await PruneSession(garden, sensing, OperatorDesk(garden)).run(31)
    assert result["pruned"] == ["kale_1", "kale_1"] and result["skipped"] == []
    assert [c[1] for c in garden.machinery.cuts] == [(38.0, 30.0), (30.0, 40.0)]
    assert garden.journal.is_done(action_key(1, 31, "kale_1#2", "prune"))
    again = await PruneSession(garden, sensing, OperatorDesk(garden)).run(31)
    assert again["skipped"] == ["kale_1", "kale_1"] and len(garden.machinery.cuts) == 2


async def test_a_prune_session_paused_while_sensing_waits_before_its_first_cut(
    garden: Garden,
) -> None:
    cut = PlannedPrune("kale_1", (30.0, 30.0), 10.0, (38.0, 30.0), 0.15, "planned")
    garden.journal.plan(action_key(1, 31, "kale_1", "prune"), 1, 31, "kale_1", "prune",
                        {**cut.to_dict(), "tool": "rotary"})
    garden.machine.to(AppState.SENSING, "session")
    garden.machine.to(AppState.PAUSED, "pause command")
    garden.paused.clear()
    sensing = SensingJob(garden, FakeCamera(None), None)  # type: ignore[arg-type]
    session = asyncio.ensure_future(PruneSession(garden, sensing, OperatorDesk(garden)).run(31))
    await asyncio.sleep(0.05)
    assert garden.machine.state == AppState.PAUSED and not session.done()
    assert garden.machinery.cuts == []  # it did not cut while paused
    garden.machine.resume("resume command")
    garden.paused.set()
    assert (await session)["pruned"] == ["kale_1"]


# -- the schedule -------------------------------------------------------------------------------


class Runs(Garden):
    busy = False

    async def run_action(self, coro: Awaitable[Any]) -> Any:
        return await coro

    async def irrigate(self, day: int) -> dict[str, Any]:
        return {"ok": True}

    async def capture_action(self, day: int) -> dict[str, Any]:
        return {"ok": True}

    async def estimate(self, day: int) -> GardenState | None:
        return None

    async def prune_session(self, day: int) -> dict[str, Any]:
        return {"ok": True}


async def test_the_schedule_records_missed_days_and_runs_what_is_due(
    tmp_path: Path, garden: Garden,
) -> None:
    runs = Runs(garden.config, SimClock(START + dt.timedelta(days=2, hours=2), 0.0),
                Journal(tmp_path / "runs.sqlite"))
    runner = ScheduleRunner(runs)
    runner.record_missed(runs.clock.now())
    await runs.journal_thread.run(lambda: None)
    missed = {r["key"] for r in runs.journal.missed_tasks(1)}
    assert {"irrigate@0", "irrigate@1", "estimate@0", "estimate@1"} <= missed
    assert "irrigate@2" not in missed  # 09:00 today: within the grace period, runs now
    task = next(t for t in runs.schedule.between(START + dt.timedelta(days=2),
                                                 runs.clock.now()) if t.kind == "irrigate")
    await runner.run_task(task)
    assert runs.journal.task_status(1, task.key) == "done"
    estimate = next(t for t in runs.schedule.between(
        START + dt.timedelta(days=2), START + dt.timedelta(days=3)) if t.kind == "estimate")
    await runner.run_task(estimate)  # the estimate failed: recorded so, with its reason
    assert runs.journal.task_status(1, estimate.key) == "failed"
    runs.worker.close()
    await runs.journal_thread.close()
