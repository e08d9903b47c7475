"""Irrigation: each plant its dose, one plant at a time along a short path, each dose
journaled before and after, and each step of its sequence as it starts and ends (in the
journal's `cut_steps`, under the dose's key). A restart never gives a finished dose
again, nor one whose valve may have opened (its `dose` step started: the plant may have
had part of it, and over-watering is the worse error); a dose the service died, was
stopped or failed before its valve could open is given."""

from __future__ import annotations

import asyncio
import functools
from typing import Any

from drivers.farmbot.errors import FarmbotError
from drivers.tools.errors import SequenceFailed, ToolError
from drivers.tools.records import STEP_HOOK
from drivers.tools.toolkit import short_path
from edge.app.context import GardenContext, worth_another_try
from edge.app.journal import action_key, manual_stamp
from edge.app.machine import AppState

DOSE_PLAN_STEP = "dose plan"  # journaled before an attempt's sequence: what it gives


class IrrigationJob:
    """Waters the garden through the machinery."""

    def __init__(self, garden: GardenContext) -> None:
        self.garden = garden

    async def irrigate(self, day: int, plants: list[str] | None = None,
                       dose_ml: float | None = None, *, manual: bool = False) -> dict[str, Any]:
        """Water `plants` (default all) with `dose_ml` each (default the schedule's); the
        result document: watered, skipped (already done), failed."""
        garden = self.garden
        journal = garden.journal_thread
        report = garden.report
        garden.machine.to(AppState.IRRIGATING, "manual irrigation" if manual else
                          f"scheduled irrigation of day {day}")
        dose = dose_ml if dose_ml is not None else garden.config.schedule.dose_ml
        half = garden.config.garden.half
        chosen = [p for p in garden.placement.plants if plants is None or p.id in plants]
        action = "irrigate-manual" if manual else "irrigate"
        stamp = manual_stamp(garden.clock.now()) if manual else None
        centres = [p.seed_cm for p in chosen]
        order = [chosen[i] for i in short_path((0.0, 0.0), centres)]
        given, skipped, failed = [], [], []
        for plant in order:
            name = f"{action}@{stamp}" if stamp else action
            key = action_key(garden.cycle, day, plant.id, name)
            status = await journal.run(journal.journal.plan, key, garden.cycle, day, plant.id,
                                       name, {"dose_ml": dose})
            if status == "done" or (status != "planned"
                                    and await self._valve_may_have_opened(key, status)):
                skipped.append(plant.id)
                continue
            retries = 0
            while True:
                await garden.checkpoint()
                report.set_action("irrigating", plant.id)
                await journal.run(journal.journal.start, key)
                attempt = await self._journal_attempt(day, key, plant.id, dose)
                token = STEP_HOOK.set(functools.partial(self._journal_step, day, key, attempt))
                try:
                    record = await garden.tool_step(garden.machinery.irrigate(
                        {plant.id: plant.seed_cm}, dose, half=half))
                except asyncio.CancelledError:
                    await journal.run(journal.journal.finish, key, "cancelled",
                                      error=garden.why_cancelled())
                    raise
                except (SequenceFailed, ToolError, FarmbotError) as exc:
                    outcome = await self._after_failure(day, plant.id, key, exc)
                    if outcome == "retry" and retries < 1:
                        retries += 1  # no water was given: the next try waits for the link
                        continue
                    if outcome == "given":
                        given.append(plant.id)
                    elif outcome == "partly":
                        skipped.append(plant.id)
                    else:
                        failed.append(plant.id)
                    break
                finally:
                    STEP_HOOK.reset(token)
                ml = sum(d.dose_ml for d in record.doses)
                await journal.run(journal.journal.finish, key, "done", record.to_dict())
                await journal.run(journal.journal.save_dose, key, garden.cycle, day, plant.id, ml)
                report.event("irrigated", day=day, plant=plant.id, dose_ml=ml, key=key)
                given.append(plant.id)
                break
        await garden.tool_keeper.put_back("the end of the irrigation")
        return {"ok": not failed, "day": day, "watered": given, "skipped": skipped,
                "failed": failed, "dose_ml": dose,
                **({"reason": f"irrigation failed for {failed}"} if failed else {})}

    async def _valve_may_have_opened(self, key: str, status: str) -> bool:
        """Whether an earlier attempt at dose `key` (journaled `status`: interrupted by a
        stop of the service, cancelled, failed) may have opened the valve: its `dose` step
        started (journaled as it started, or in the record of a sequence that failed).
        Without journaled steps (a journal older than them) an interrupted dose counts as
        opened, as it always did."""
        journal = self.garden.journal_thread
        row = await journal.run(journal.journal.action, key)
        recorded = (row.result or {}).get("steps") if row is not None else None
        if any(isinstance(s, dict) and s.get("name") == "dose" for s in recorded or ()):
            return True
        steps = await journal.run(journal.journal.cut_steps, key)
        if not steps:
            return status == "interrupted"
        return any(r["step"] == "dose" for r in steps)

    async def _journal_attempt(self, day: int, key: str, plant: str, dose_ml: float) -> int:
        """A new attempt at dose `key`, journaled before anything moves; its number."""
        journal = self.garden.journal_thread
        earlier = await journal.run(journal.journal.cut_steps, key)
        attempt = 1 + max((int(r["attempt"]) for r in earlier), default=0)
        await self._journal_step(day, key, attempt, DOSE_PLAN_STEP, "start", None,
                                 {"plant": plant, "dose_ml": dose_ml})
        return attempt

    async def _journal_step(self, day: int, key: str, attempt: int, step: str, phase: str,
                            ok: bool | None, detail: dict[str, Any]) -> None:
        """A step of the irrigation sequence as it starts and ends (its STEP_HOOK)."""
        journal = self.garden.journal_thread
        await journal.run(journal.journal.record_cut_step, key, self.garden.cycle, day,
                          attempt, step, phase, ok, detail)

    async def _after_failure(self, day: int, plant: str, key: str, exc: Exception) -> str:
        """A dose whose sequence failed, journaled as what happened: "given" (the dose step
        finished: the plant had its water, whatever failed after), "partly" (the valve was
        open when it failed: not given again, recorded interrupted), "retry" (no water yet,
        and the link or a motion failed: worth_another_try), or "failed"."""
        garden = self.garden
        journal = garden.journal_thread
        record = exc.record if isinstance(exc, SequenceFailed) else None
        result = record.to_dict() if record is not None else None
        steps = record.steps if record is not None else ()
        dosed = [s for s in steps if s.name == "dose"]
        if dosed and dosed[-1].ok and record is not None:
            ml = sum(d.dose_ml for d in record.doses)
            await journal.run(journal.journal.finish, key, "done", result, str(exc))
            await journal.run(journal.journal.save_dose, key, garden.cycle, day, plant, ml)
            garden.report.event("irrigated", day=day, plant=plant, dose_ml=ml, key=key,
                                after_failure=str(exc))
            return "given"
        if dosed:
            await journal.run(journal.journal.finish, key, "interrupted", result,
                              f"the valve was open when the dose failed ({exc}): the plant "
                              f"may have had part of it; not given again")
            garden.report.error("irrigation", f"{plant}: dose interrupted: {exc}", day)
            return "partly"
        await journal.run(journal.journal.finish, key, "failed", result, str(exc))
        garden.report.error("irrigation", f"{plant}: {exc}", day)
        return "retry" if worth_another_try(exc) else "failed"
