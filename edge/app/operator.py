"""The operator's part in a prune session: a cut whose servoing failed waits for a
correction (`cmd/correct`: a point to cut at, or skip), up to `perception.operator_timeout_s`
on the garden's clock."""

from __future__ import annotations

import asyncio
import datetime as dt
from typing import Any

from edge.app.commands import CorrectCommand, reply
from edge.app.context import GardenContext
from edge.app.planner import PlannedPrune


class OperatorDesk:
    """The cuts waiting for an operator, and the answers that reach them."""

    def __init__(self, garden: GardenContext) -> None:
        self.garden = garden
        self._corrections: dict[str, asyncio.Future[tuple[float, float] | None]] = {}
        self._planned: dict[str, tuple[float, float]] = {}

    def waiting(self) -> list[str]:
        """The plants whose cut waits for a correction now, sorted."""
        return sorted(plant for plant, f in self._corrections.items() if not f.done())

    async def wait_for_correction(self, day: int, cut: PlannedPrune, reason: str
                                  ) -> tuple[float, float] | None:
        """Publish the failed cut and wait for `cmd/correct`; the point to cut at, or None
        for skip (the answer, or the timeout)."""
        garden = self.garden
        timeout_s = garden.config.perception.operator_timeout_s
        future: asyncio.Future[tuple[float, float] | None] = \
            asyncio.get_running_loop().create_future()
        self._corrections[cut.plant] = future
        self._planned[cut.plant] = (float(cut.point_cm[0]), float(cut.point_cm[1]))
        garden.report.set_action("waiting for an operator", cut.plant)
        garden.report.event(
            "operator needed", day=day, plant=cut.plant, reason=reason,
            planned_point_cm=list(cut.point_cm), center_cm=list(cut.center_cm),
            timeout_s=timeout_s,
            answer=f"cmd/correct {{\"plant\": \"{cut.plant}\", \"point_cm\": [x, y]}},"
                   " {\"planned\": true} or {\"skip\": true}")
        # the timeout runs on the garden's clock (wall or simulated), like the schedule
        deadline = asyncio.ensure_future(garden.clock.sleep_until(
            garden.clock.now() + dt.timedelta(seconds=timeout_s)))
        try:
            await asyncio.wait({future, deadline}, return_when=asyncio.FIRST_COMPLETED)
            if future.done():
                return future.result()
            garden.report.event("operator timeout", day=day, plant=cut.plant,
                                timeout_s=timeout_s)
            return None
        finally:
            deadline.cancel()
            self._corrections.pop(cut.plant, None)
            self._planned.pop(cut.plant, None)
            if not future.done():
                future.cancel()

    def correct(self, command: CorrectCommand) -> dict[str, Any]:
        """An operator's answer to a waiting cut; the reply document."""
        name, cid = "correct", command.id
        plant = command.plant
        if plant is None:
            waiting_now = self.waiting()
            if len(waiting_now) != 1:
                return reply(name, "refused", cid,
                             "name the plant: " + (f"cuts of {waiting_now} wait" if waiting_now
                                                   else "no cut waits for a correction"))
            plant = waiting_now[0]
        waiting = self._corrections.get(plant)
        if waiting is None or waiting.done():
            return reply(name, "refused", cid, f"no cut of {plant!r} waits for a "
                                               f"correction (waiting: {self.waiting() or 'none'})")
        point = None
        if command.planned:
            point = self._planned[plant]
        elif command.point_cm is not None:
            bed = self.garden.placement.bed
            x, y = command.point_cm
            if not bed.contains(x, y):
                return reply(name, "error", cid, f"point_cm ({x:g}, {y:g}) is outside the bed"
                                                 f" (0-{bed.width_cm:g} x 0-{bed.height_cm:g} cm)")
            point = (float(x), float(y))
        waiting.set_result(point)
        return reply(name, "done", cid, detail={
            "plant": plant, "point_cm": list(point) if point else None,
            "skip": point is None})
