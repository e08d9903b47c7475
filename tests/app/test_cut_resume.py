"""A cut that an earlier attempt (a pause, a restart after kill -9) or a failure left
unfinished: cut again only when the blade never reached the leaf, or the on-board camera
shows the leaf still there; a cut the blade went through is journaled done, whatever failed
after it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from drivers.farmbot.errors import AxisStalled, FirmwareTimeout, LinkLost
from drivers.tools.errors import SequenceFailed, ToolError
from drivers.tools.records import PruneRecord, StepRecord
from edge.app.cut_progress import progress_of
from edge.app.journal import action_key
from edge.app.operator import OperatorDesk
from edge.app.planner import PlannedPrune
from edge.app.prune_session import PruneSession
from edge.app.sensing import SensingJob
from tests.app.rooms import FakeCamera, FakeMachinery, Garden

CUT = PlannedPrune("kale_1", (30.0, 30.0), 10.0, (38.0, 30.0), 0.15, "planned")
KEY = action_key(1, 31, "kale_1", "prune")


def _leafy(seed: int) -> np.ndarray:
    """An on-board image: a textured leaf in the middle (another seed: another texture)."""
    rng = np.random.default_rng(seed)
    return rng.integers(0, 255, (90, 120, 3), dtype=np.uint8)


def _plan(garden: Garden) -> None:
    garden.journal.plan(KEY, 1, 31, CUT.plant, "prune", {**CUT.to_dict(), "tool": "rotary"})


def _earlier(garden: Garden, steps: list[tuple[str, str, bool | None]],
             before: Path | None = None) -> None:
    """A first attempt that got as far as `steps`, then the service died."""
    garden.journal.start(KEY)
    garden.journal.record_cut_step(KEY, 1, 31, 1, "cut point", "start", None, {
        "point_cm": [38.0, 30.0], "tool": "rotary",
        "before_image": None if before is None else str(before)})
    for step, phase, ok in steps:
        garden.journal.record_cut_step(KEY, 1, 31, 1, step, phase, ok)
    garden.journal.mark_interrupted()


def _session(garden: Garden, onboard: FakeCamera | None = None) -> PruneSession:
    sensing = SensingJob(garden, FakeCamera(None), None)  # type: ignore[arg-type]
    return PruneSession(garden, sensing, OperatorDesk(garden), onboard=onboard)


LOWERING = [("motor on", "start", None), ("motor on", "end", True), ("lower", "start", None)]
LOWERED = [*LOWERING, ("lower", "end", True)]


def test_progress_of_a_cut_from_its_steps() -> None:
    assert progress_of("rotary", LOWERED) == "made"
    assert progress_of("rotary", LOWERING) == "maybe"
    assert progress_of("rotary", [("motor on", "end", True)]) == "none"
    assert progress_of("shears", [("lower", "end", True)]) == "none"  # open blades cut nothing
    assert progress_of("shears", [("close and reopen", "start", None)]) == "maybe"
    assert progress_of("shears", [("close and reopen", "end", True)]) == "made"


async def test_a_cut_made_before_the_restart_is_not_made_again(garden: Garden) -> None:
    _plan(garden)
    _earlier(garden, [*LOWERED, ("raise", "start", None)])  # killed while raising
    result = await _session(garden).run(31)
    assert result["pruned"] == ["kale_1"] and garden.machinery.cuts == []
    row = garden.journal.action(KEY)
    assert row is not None and row.status == "done" and row.result["cut_made"] == "made"
    assert garden.journal.rows("prunes")[-1]["outcome"] == "done"


async def test_a_cut_whose_blade_never_reached_the_leaf_is_made(garden: Garden) -> None:
    _plan(garden)
    _earlier(garden, [("mount", "start", None), ("mount", "end", True),
                      ("travel to cut", "start", None)])
    result = await _session(garden).run(31)
    assert result["pruned"] == ["kale_1"] and len(garden.machinery.cuts) == 1
    attempts = {r["attempt"] for r in garden.journal.cut_steps(KEY)}
    assert attempts == {1, 2}


async def test_a_maybe_cut_without_a_camera_is_not_cut_blindly(garden: Garden) -> None:
    _plan(garden)
    _earlier(garden, LOWERING)
    result = await _session(garden).run(31)
    assert result["pruned"] == ["kale_1"] and garden.machinery.cuts == []
    row = garden.journal.action(KEY)
    assert row is not None and row.result["cut_made"] == "maybe"
    assert "not cut again" in row.result["note"]


@pytest.mark.parametrize(("after_seed", "recut"), [(1, True), (2, False)])
async def test_a_maybe_cut_is_looked_at_and_cut_again_only_if_the_leaf_is_there(
        garden: Garden, tmp_path: Path, after_seed: int, recut: bool) -> None:
    before = tmp_path / "before.png"
    cv2.imwrite(str(before), _leafy(1))
    _plan(garden)
    _earlier(garden, LOWERING, before)
    camera = FakeCamera(_leafy(after_seed))  # seed 1: the same leaf, still there
    result = await _session(garden, camera).run(31)
    assert result["pruned"] == ["kale_1"]
    assert camera.shots >= 1
    assert len(garden.machinery.cuts) == (1 if recut else 0)
    row = garden.journal.action(KEY)
    assert row is not None and row.status == "done"
    if not recut:
        assert row.result["cut_check"]["leaf_gone"] is True


class FailingMachinery(FakeMachinery):
    """The cut fails with `error` after the steps `steps` (once; then it works)."""

    def __init__(self, steps: list[StepRecord], error: Exception, failures: int = 1) -> None:
        super().__init__()
        self.steps, self.error, self.calls, self.failures = steps, error, 0, failures

    async def prune(self, center: Any, point: Any, tool: str, *, half: str) -> PruneRecord:
        self.calls += 1
        if self.calls > self.failures:
            return await super().prune(center, point, tool, half=half)
        record = PruneRecord(tool, None, half, tuple(center), tuple(point), (0.0, 0.0), "now",
                             1.0, "failed", tuple(self.steps), error=str(self.error))
        raise SequenceFailed(f"prune failed: {self.error}", record) from self.error


def _step(name: str, ok: bool = True) -> StepRecord:
    return StepRecord(name, 0.0, 0.1, ok)


async def test_a_cut_that_went_through_is_done_whatever_failed_after(garden: Garden) -> None:
    garden.machinery = FailingMachinery(  # type: ignore[assignment]
        [_step("motor on"), _step("lower"), _step("raise", ok=False)],
        LinkLost("the USB cable came out"))
    _plan(garden)
    result = await _session(garden).run(31)
    assert result["pruned"] == ["kale_1"] and result["failed"] == []
    row = garden.journal.action(KEY)
    assert row is not None and row.status == "done" and row.result["cut_made"] == "made"
    assert "USB" in (row.error or "")
    assert garden.machinery.calls == 1  # not cut again


async def test_a_link_lost_before_the_blade_reached_the_leaf_is_tried_again(
        garden: Garden) -> None:
    garden.machinery = FailingMachinery(  # type: ignore[assignment]
        [_step("mount"), _step("travel to measure", ok=False)], LinkLost("board reset"))
    _plan(garden)
    result = await _session(garden).run(31)
    assert result["pruned"] == ["kale_1"]
    assert garden.machinery.calls == 2


def _timeout() -> FirmwareTimeout:
    return FirmwareTimeout("G00 X553 Y374 Z0 Q108 failed: timeout (R03 V2)", code=2,
                           command="G00 X553 Y374 Z0", axis="x")


async def test_an_axis_timeout_before_the_leaf_is_tried_once_more(garden: Garden) -> None:
    garden.machinery = FailingMachinery(  # type: ignore[assignment]
        [_step("mount"), _step("travel to measure", ok=False)], _timeout())
    _plan(garden)
    result = await _session(garden).run(31)
    assert result["pruned"] == ["kale_1"] and garden.machinery.calls == 2
    row = garden.journal.action(KEY)
    assert row is not None and row.status == "done"


async def test_an_axis_that_times_out_again_fails_the_cut(garden: Garden) -> None:
    garden.machinery = FailingMachinery(  # type: ignore[assignment]
        [_step("mount"), _step("travel to measure", ok=False)], _timeout(), failures=2)
    _plan(garden)
    result = await _session(garden).run(31)
    assert result["failed"] == ["kale_1"] and garden.machinery.calls == 2
    row = garden.journal.action(KEY)
    assert row is not None and row.status == "failed" and "timeout" in (row.error or "")


async def test_a_stall_after_the_blade_went_through_is_not_cut_again(garden: Garden) -> None:
    stall = AxisStalled("stalled on z", code=13, command="G00 X1 Y1 Z0", axis="z")
    garden.machinery = FailingMachinery(  # type: ignore[assignment]
        [_step("motor on"), _step("lower"), _step("raise", ok=False)], stall)
    _plan(garden)
    result = await _session(garden).run(31)
    assert result["pruned"] == ["kale_1"] and garden.machinery.calls == 1


async def test_a_refused_mount_is_not_tried_again(garden: Garden) -> None:
    garden.machinery = FailingMachinery(  # type: ignore[assignment]
        [_step("mount", ok=False)], ToolError("the verification pin says no tool"))
    _plan(garden)
    result = await _session(garden).run(31)
    assert result["failed"] == ["kale_1"] and garden.machinery.calls == 1


class FailingNozzle(FakeMachinery):
    """The first dose's sequence fails with `error` after `steps` (with `given` mL)."""

    def __init__(self, steps: list[StepRecord], error: Exception, given: float) -> None:
        super().__init__()
        self.steps, self.error, self.given, self.calls = steps, error, given, 0

    async def irrigate(self, plants: dict[str, Any], dose_ml: float, *, half: str) -> Any:
        from drivers.tools.records import IrrigationRecord, PlantDose

        self.calls += 1
        if self.calls > 1:
            return await super().irrigate(plants, dose_ml, half=half)
        (name, center), = plants.items()
        doses = (PlantDose(name, center, self.given, 1.0),) if self.given else ()
        record = IrrigationRecord(half, (name,), doses, self.given, 0.0, "now", 1.0, "failed",
                                  tuple(self.steps), str(self.error))
        raise SequenceFailed(f"irrigation failed: {self.error}", record) from self.error


async def test_a_dose_given_before_a_failure_is_journaled_given(garden: Garden) -> None:
    from edge.app.irrigation import IrrigationJob

    garden.machinery = FailingNozzle(  # type: ignore[assignment]
        [_step("travel"), _step("dose"), _step("raise", ok=False)], LinkLost("reset"), 150.0)
    result = await IrrigationJob(garden).irrigate(2, ["kale_1"], 150.0)
    assert result["watered"] == ["kale_1"] and garden.machinery.calls == 1
    assert [r["dose_ml"] for r in garden.journal.rows("doses")] == [150.0]


async def test_a_dose_whose_travel_timed_out_is_tried_once_more(garden: Garden) -> None:
    from edge.app.irrigation import IrrigationJob

    garden.machinery = FailingNozzle(  # type: ignore[assignment]
        [_step("mount nozzle"), _step("travel", ok=False)], _timeout(), 0.0)
    result = await IrrigationJob(garden).irrigate(2, ["kale_1"], 150.0)
    assert result["watered"] == ["kale_1"] and garden.machinery.calls == 2
    assert [r["dose_ml"] for r in garden.journal.rows("doses")] == [150.0]


async def test_a_dose_cut_short_is_not_given_again(garden: Garden) -> None:
    from edge.app.irrigation import IrrigationJob

    garden.machinery = FailingNozzle(  # type: ignore[assignment]
        [_step("travel"), _step("dose", ok=False)], LinkLost("USB"), 0.0)
    job = IrrigationJob(garden)
    first = await job.irrigate(2, ["kale_1"], 150.0)
    assert first["skipped"] == ["kale_1"] and garden.machinery.calls == 1
    row = garden.journal.action(action_key(1, 2, "kale_1", "irrigate"))
    assert row is not None and row.status == "interrupted" and "not given again" in row.error
    again = await job.irrigate(2, ["kale_1"], 150.0)
    assert again["skipped"] == ["kale_1"] and garden.machinery.calls == 1


async def test_a_dose_the_link_stopped_before_any_water_is_tried_again(garden: Garden) -> None:
    from edge.app.irrigation import IrrigationJob

    garden.machinery = FailingNozzle(  # type: ignore[assignment]
        [_step("mount nozzle"), _step("travel", ok=False)], LinkLost("USB"), 0.0)
    result = await IrrigationJob(garden).irrigate(2, ["kale_1"], 150.0)
    assert result["watered"] == ["kale_1"] and garden.machinery.calls == 2


def _dose_attempt(garden: Garden, steps: list[str], status: str = "interrupted") -> str:
    """An earlier attempt at kale_1's dose of day 2 that journaled `steps` as started and
    then ended `status` (interrupted: the service died)."""
    key = action_key(1, 2, "kale_1", "irrigate")
    garden.journal.plan(key, 1, 2, "kale_1", "irrigate", {"dose_ml": 150.0})
    garden.journal.start(key)
    for step in ["dose plan", *steps]:
        garden.journal.record_cut_step(key, 1, 2, 1, step, "start")
    if status == "interrupted":
        garden.journal.mark_interrupted()
    else:
        garden.journal.finish(key, status, error="e-stopped")
    return key


async def test_a_dose_the_service_died_before_its_valve_opened_is_given(garden: Garden) -> None:
    from edge.app.irrigation import IrrigationJob

    _dose_attempt(garden, ["mount nozzle", "travel"])  # kill -9 on the way to the plant
    result = await IrrigationJob(garden).irrigate(2, ["kale_1"], 150.0)
    assert result["watered"] == ["kale_1"]
    assert [r["dose_ml"] for r in garden.journal.rows("doses")] == [150.0]


@pytest.mark.parametrize("status", ["interrupted", "cancelled"])
async def test_a_dose_whose_valve_may_have_opened_is_never_given_again(garden: Garden,
                                                                       status: str) -> None:
    """Killed (interrupted) or e-stopped (cancelled) once the dose step had started: the
    plant may have had its water."""
    from edge.app.irrigation import IrrigationJob

    _dose_attempt(garden, ["mount nozzle", "travel", "dose"], status)
    result = await IrrigationJob(garden).irrigate(2, ["kale_1"], 150.0)
    assert result["skipped"] == ["kale_1"] and garden.machinery.doses == []
    assert garden.journal.rows("doses") == []


async def test_an_interrupted_dose_without_journaled_steps_is_not_given(garden: Garden) -> None:
    """A journal from before the dose steps were journaled: as it always was."""
    from edge.app.irrigation import IrrigationJob

    key = action_key(1, 2, "kale_1", "irrigate")
    garden.journal.plan(key, 1, 2, "kale_1", "irrigate", {"dose_ml": 150.0})
    garden.journal.start(key)
    garden.journal.mark_interrupted()
    result = await IrrigationJob(garden).irrigate(2, ["kale_1"], 150.0)
    assert result["skipped"] == ["kale_1"] and garden.machinery.doses == []
