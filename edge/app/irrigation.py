"""Irrigation: each plant its dose, one plant at a time along a short path, each dose
journaled before and after (a restart never gives a finished dose again)."""

from __future__ import annotations

import asyncio
from typing import Any

from drivers.farmbot.errors import FarmbotError
from drivers.tools.errors import SequenceFailed, ToolError
from drivers.tools.toolkit import short_path
from edge.app.context import GardenContext, Paused, link_failed
from edge.app.journal import action_key, manual_stamp
from edge.app.machine import AppState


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
            if status in ("done", "interrupted"):
                skipped.append(plant.id)
                continue
            link_retries = 0
            while True:
                await garden.checkpoint()
                report.set_action("irrigating", plant.id)
                await journal.run(journal.journal.start, key)
                try:
                    record = await garden.tool_step(garden.machinery.irrigate(
                        {plant.id: plant.seed_cm}, dose, half=half))
                except Paused:
                    await journal.run(journal.journal.finish, key, "cancelled", error="paused")
                    continue
                except asyncio.CancelledError:
                    await journal.run(journal.journal.finish, key, "cancelled",
                                      error=garden.why_cancelled())
                    raise
                except (SequenceFailed, ToolError, FarmbotError) as exc:
                    outcome = await self._after_failure(day, plant.id, key, exc)
                    if outcome == "retry" and link_retries < 1:
                        link_retries += 1  # no water was given: the next try waits for the link
                        continue
                    if outcome == "given":
                        given.append(plant.id)
                    elif outcome == "partly":
                        skipped.append(plant.id)
                    else:
                        failed.append(plant.id)
                    break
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

    async def _after_failure(self, day: int, plant: str, key: str, exc: Exception) -> str:
        """A dose whose sequence failed, journaled as what happened: "given" (the dose step
        finished: the plant had its water, whatever failed after), "partly" (the valve was
        open when it failed: not given again, recorded interrupted), "retry" (no water yet,
        and the link failed), or "failed"."""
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
        return "retry" if link_failed(exc) else "failed"
