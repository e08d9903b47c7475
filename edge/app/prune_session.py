"""A prune session: the day's state (estimated now if missing), the plan (policy, prune
points), then each cut: servo the on-board camera over the point, measure and cut, compare
before and after, journal. A finished cut is never repeated."""

from __future__ import annotations

import asyncio
import contextlib
import functools
import json
import logging
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from drivers.camera import CameraError, CameraSource
from drivers.farmbot.errors import FarmbotError
from drivers.tools.errors import SequenceFailed, ToolError
from drivers.tools.records import STEP_HOOK
from edge.app.context import GardenContext, Paused, worth_another_try
from edge.app.cut_progress import (
    CUT_POINT_STEP,
    events_of_record,
    events_of_rows,
    last_cut_point,
    progress_of,
)
from edge.app.journal import action_key, manual_stamp
from edge.app.machine import AppState
from edge.app.operator import OperatorDesk
from edge.app.planner import PlannedPrune, Sensing, plan_one, plan_session
from edge.app.sensing import SensingJob
from edge.garden.cuts import cut_effect
from edge.garden.state import GardenState
from edge.perception.prunepoints import PrunePointModel
from edge.perception.servo import (
    Localiser,
    OnboardCameraModel,
    StepRefused,
    check_cut,
    servo_to,
)

log = logging.getLogger(__name__)


class PruneSession:
    """Plans and makes the cuts of one garden; `onboard` (the gantry's camera) may be
    swapped (tests)."""

    def __init__(self, garden: GardenContext, sensing: SensingJob, operator: OperatorDesk, *,
                 prune_model: PrunePointModel | None = None,
                 onboard: CameraSource | None = None,
                 onboard_model: OnboardCameraModel | None = None) -> None:
        self.garden = garden
        self.sensing = sensing
        self.operator = operator
        self.prune_model = prune_model
        self.onboard = onboard
        self.onboard_model = onboard_model
        self._localiser: tuple[Sensing, Localiser] | None = None  # for the day's image
        # the last on-board image and the bed point the head was commanded over for it
        self._onboard_seen: tuple[tuple[float, float], np.ndarray] | None = None

    async def run(self, day: int, *, plant: str | None = None, rate: float | None = None,
                  tool: str | None = None, manual: bool = False) -> dict[str, Any]:
        """The session of `day` (or one commanded cut of `plant` by `rate`); its result
        document: pruned, failed, skipped (already done), not cut (servoing)."""
        garden = self.garden
        journal = garden.journal_thread
        report = garden.report
        tool = tool or garden.config.garden.tool
        action = "prune-manual" if manual else "prune"
        planned = [] if manual else await self._planned(day, action)
        if not planned:
            state = await self.sensing.state_of(day)
            if state is None:
                state = await self.sensing.estimate(day)
            if state is None:
                return {"ok": False, "day": day, "reason": f"no state for day {day}: "
                        f"{report.status.last_error}"}
            garden.machine.to(AppState.PLANNING, f"planning the prunes of day {day}")
            report.set_action("planning")
            history = await self._history(day)
            if plant is not None:
                one = await garden.worker.run(
                    "planning", functools.partial(
                        plan_one, state, plant, rate or 0.15, "prune command", history=history,
                        sensing=self.sensing.sensing, model=self.prune_model))
                planned = [one] if one else []
            else:
                planned = await garden.worker.run(
                    "planning", functools.partial(
                        plan_session, state, garden.config.garden.policy, garden.params, day,
                        history=history, sensing=self.sensing.sensing, model=self.prune_model,
                        cut=cut_effect(tool),
                        cuts_per_plant=garden.config.garden.cuts_per_plant,
                        share_basis=garden.config.garden.over_representation))
            stamp = manual_stamp(garden.clock.now()) if manual else None
            name = f"{action}@{stamp}" if stamp else action
            for cut in planned:
                await journal.run(journal.journal.plan,
                                  action_key(garden.cycle, day, cut.key_plant, name), garden.cycle,
                                  day, cut.plant, name, {**cut.to_dict(), "tool": tool})
            report.event("prunes planned", day=day, plants=[c.plant for c in planned])
            keys = [action_key(garden.cycle, day, c.key_plant, name) for c in planned]
        else:
            keys = [action_key(garden.cycle, day, c.key_plant, action) for c in planned]
        garden.machine.to(AppState.PRUNING, f"pruning {len(planned)} plants on day {day}")
        done, failed, skipped, not_cut = [], [], [], []
        for cut, key in zip(planned, keys, strict=True):
            if await journal.run(journal.journal.is_done, key):
                skipped.append(cut.plant)
                continue
            outcome = await self._prune_one(day, cut, key, tool)
            {"done": done, "failed": failed, "not cut": not_cut}[outcome].append(cut.plant)
        await garden.tool_keeper.put_back("the end of the prune session")
        report.event("prune session", day=day, pruned=done, failed=failed, skipped=skipped,
                     not_cut=not_cut)
        return {"ok": not failed, "day": day, "pruned": done, "failed": failed,
                "skipped": skipped, "not_cut": not_cut,
                **({"reason": f"cuts failed: {failed}"} if failed else {})}

    async def _history(self, day: int) -> list[GardenState]:
        """The journaled states of the days before `day` (the last history_days)."""
        journal = self.garden.journal_thread
        rows = await journal.run(journal.journal.rows, "states", self.garden.cycle)
        earlier = sorted((r for r in rows if r["day"] < day), key=lambda r: r["day"])
        keep = earlier[-self.garden.config.perception.history_days:]
        return [GardenState.from_dict(json.loads(r["state"])) for r in keep]

    async def _planned(self, day: int, action: str) -> list[PlannedPrune]:
        journal = self.garden.journal_thread
        rows = [r for r in await journal.run(journal.journal.actions, self.garden.cycle, day,
                                             action) if r.plan]
        return [PlannedPrune.from_dict(r.plan) for r in rows if r.plan is not None]

    async def _prune_one(self, day: int, cut: PlannedPrune, key: str, tool: str) -> str:
        """One planned cut: servo, cut, verify. "done", "failed" or "not cut" (servoing
        failed and the configuration or the operator said skip).

        Each attempt journals its cut point (with the before image) and every step of the
        tool sequence as it starts and ends. An attempt after an earlier one (a pause, a
        restart) first asks how far that got: a cut made is done, one the blade may have
        made is looked at with the on-board camera and cut again only if the leaf is still
        there (without a camera it is not cut again)."""
        garden = self.garden
        journal = garden.journal_thread
        report = garden.report
        half = garden.config.garden.half
        retries = 0
        while True:
            await garden.checkpoint()
            report.set_action("pruning", cut.plant)
            await journal.run(journal.journal.start, key)
            earlier = await journal.run(journal.journal.cut_steps, key)
            attempt = 1 + max((int(r["attempt"]) for r in earlier), default=0)
            point_cm: tuple[float, float] | None = None
            before: np.ndarray | None = None
            try:
                if earlier and await self._earlier_attempt_cut(day, cut, key, tool, earlier):
                    return "done"
                point_cm, servo = await self._servo(day, cut)
                if point_cm is None:
                    reason = f"not cut: {servo.get('decision')}"
                    await journal.run(journal.journal.finish, key, "skipped", {"servo": servo},
                                      reason)
                    report.event("prune skipped", day=day, plant=cut.plant, key=key,
                                 reason=reason, servo_reason=servo.get("reason"))
                    return "not cut"
                before = await self._look_at(point_cm, reuse=True)
                await self._journal_cut_point(day, key, attempt, tool, point_cm, before)
                token = STEP_HOOK.set(functools.partial(self._journal_step, day, key, attempt))
                try:
                    record = await garden.tool_step(garden.machinery.prune(
                        cut.center_cm, point_cm, tool, half=half))
                finally:
                    STEP_HOOK.reset(token)
                verdict = await self._verify_cut(point_cm, before)
            except Paused:
                await journal.run(journal.journal.finish, key, "cancelled",
                                  error="paused: the step was aborted")
                report.event("prune paused", day=day, plant=cut.plant, key=key)
                continue
            except asyncio.CancelledError:
                await journal.run(journal.journal.finish, key, "cancelled",
                                  error=garden.why_cancelled())
                raise
            except (SequenceFailed, ToolError, FarmbotError) as exc:
                outcome = await self._after_failure(day, cut, key, tool, exc, point_cm, before)
                if outcome == "retry" and retries < 1:
                    retries += 1  # the blade never reached the leaf
                    continue
                return "done" if outcome == "done" else "failed"
            verified = record.outcome == "done" and any(
                s.name == "lower" and s.ok for s in record.steps)
            doc = {**record.to_dict(), "servo": servo, "cut_check": verdict}
            if not verified:
                await journal.run(journal.journal.finish, key, "failed", doc,
                                  "the cut could not be verified")
                await journal.run(journal.journal.save_prune, key, garden.cycle, day, cut.plant,
                                  "unverified", doc)
                report.error("prune", f"{cut.plant}: the cut could not be verified", day)
                return "failed"
            await self._journal_done(day, cut, key, doc)
            report.event("pruned", day=day, plant=cut.plant, key=key, tool=tool,
                         point_cm=list(point_cm), rate=cut.rate,
                         servo_error_cm=servo.get("error_cm"),
                         leaf_gone=verdict.get("leaf_gone") if verdict else None,
                         depth_cm=record.depth_cm, duration_s=round(record.duration_s, 3))
            return "done"

    async def _journal_done(self, day: int, cut: PlannedPrune, key: str,
                            doc: dict[str, Any], error: str | None = None) -> None:
        journal = self.garden.journal_thread
        await journal.run(journal.journal.finish, key, "done", doc, error)
        await journal.run(journal.journal.save_prune, key, self.garden.cycle, day, cut.plant,
                          "done", doc)

    async def _journal_step(self, day: int, key: str, attempt: int, step: str, phase: str,
                            ok: bool | None, detail: dict[str, Any]) -> None:
        """A step of the tool sequence, as it starts and ends (the STEP_HOOK of a cut)."""
        journal = self.garden.journal_thread
        await journal.run(journal.journal.record_cut_step, key, self.garden.cycle, day,
                          attempt, step, phase, ok, detail)

    async def _journal_cut_point(self, day: int, key: str, attempt: int, tool: str,
                                 point_cm: tuple[float, float],
                                 before: np.ndarray | None) -> None:
        """Before the sequence: where it cuts, and the on-board image of the leaf kept on
        disk, for the check after a restart."""
        path = None
        if before is not None:
            folder = self.garden.config.data_path(Path("cuts"))
            path = folder / f"{key.replace('/', '_').replace('@', '-')}-a{attempt}.png"
            if not await asyncio.to_thread(_write_png, path, before):
                log.error("could not keep the before image of %s at %s", key, path)
                path = None
        await self._journal_step(day, key, attempt, CUT_POINT_STEP, "start", None, {
            "point_cm": list(point_cm), "tool": tool,
            "before_image": None if path is None else str(path)})

    async def _earlier_attempt_cut(self, day: int, cut: PlannedPrune, key: str, tool: str,
                                   earlier: list[dict[str, Any]]) -> bool:
        """Whether an earlier attempt (a pause, a restart) already cut: journaled done then
        (True); False when the cut must be made (again)."""
        report = self.garden.report
        progress = progress_of(tool, events_of_rows(earlier))
        if progress == "none":
            return False
        doc: dict[str, Any] = {"resumed": True, "cut_made": progress,
                               "attempts": max(int(r["attempt"]) for r in earlier)}
        if progress == "maybe":
            point = last_cut_point(earlier) or {}
            check = await self._check_again(point)
            doc["cut_check"] = check
            if check is not None and check.get("checked") and not check.get("leaf_gone"):
                report.event("prune resumed", day=day, plant=cut.plant, key=key,
                             decision="the leaf is still there: cut again")
                return False
            if check is None or not check.get("checked"):
                doc["note"] = ("the blade was going through the leaf when the last attempt "
                               "stopped; not cut again without an on-board image to check")
        await self._journal_done(day, cut, key, doc)
        report.event("pruned", day=day, plant=cut.plant, key=key, tool=tool, resumed=True,
                     cut_made=progress, leaf_gone=(doc.get("cut_check") or {}).get("leaf_gone"))
        return True

    async def _check_again(self, point: dict[str, Any]) -> dict[str, Any] | None:
        """Compare the journaled before image of a cut point with a new on-board image
        there; None without the image or an on-board camera."""
        path, point_cm = point.get("before_image"), point.get("point_cm")
        if not path or point_cm is None or self.onboard is None:
            return None
        before = await asyncio.to_thread(cv2.imread, str(path), cv2.IMREAD_COLOR)
        if before is None:
            log.error("the before image %s cannot be read", path)
            return None
        return await self._verify_cut((float(point_cm[0]), float(point_cm[1])), before)

    async def _after_failure(self, day: int, cut: PlannedPrune, key: str, tool: str,
                             exc: Exception, point_cm: tuple[float, float] | None,
                             before: np.ndarray | None) -> str:
        """A cut whose sequence failed: journaled as what happened. "done" when the blade
        went through (whatever failed after), "retry" when it never reached the leaf and
        the link or a motion failed (worth_another_try; the next attempt waits for the
        link), "failed" otherwise."""
        garden = self.garden
        journal = garden.journal_thread
        record = exc.record if isinstance(exc, SequenceFailed) else None
        result = record.to_dict() if record is not None else None
        progress = progress_of(tool, events_of_record(record)) if record is not None else "none"
        if progress != "none" and result is not None:
            check = None
            if progress == "maybe" and point_cm is not None:
                with contextlib.suppress(SequenceFailed, ToolError, FarmbotError, Paused):
                    check = await self._verify_cut(point_cm, before)
            leaf_there = check is not None and check.get("checked") and not check.get(
                "leaf_gone")
            if not leaf_there:
                doc = {**result, "cut_made": progress, "cut_check": check}
                await self._journal_done(day, cut, key, doc, error=str(exc))
                garden.report.event("pruned", day=day, plant=cut.plant, key=key, tool=tool,
                                    cut_made=progress, after_failure=str(exc))
                return "done"
        await journal.run(journal.journal.finish, key, "failed", result, str(exc))
        if result is not None:
            await journal.run(journal.journal.save_prune, key, garden.cycle, day, cut.plant,
                              "failed", result)
        garden.report.error("prune", f"{cut.plant}: {exc}", day)
        return "retry" if progress == "none" and worth_another_try(exc) else "failed"
    async def _look_at(self, point_cm: tuple[float, float], *,
                       reuse: bool = False) -> np.ndarray | None:
        """An on-board image with the head over `point_cm` (for verifying the cut); None
        without an on-board camera, with verification off, or when the camera fails.
        `reuse`: servoing's last image when it was taken over this point."""
        garden = self.garden
        if not garden.config.perception.verify_cuts or self.onboard is None:
            return None
        seen, self._onboard_seen = self._onboard_seen, None
        if reuse and seen is not None and math.dist(seen[0], point_cm) < 1e-6:
            return seen[1]
        await garden.tool_step(garden.machinery.travel_over(point_cm,
                                                            half=garden.config.garden.half))
        try:
            return (await self.onboard.capture()).image_bgr
        except CameraError as exc:
            log.warning("on-board camera for the cut check: %s", exc)
            return None

    async def _verify_cut(self, point_cm: tuple[float, float], before: np.ndarray | None
                          ) -> dict[str, Any] | None:
        """Compare the leaf's region (a centred square a third of the image high) before and
        after the cut (seed paper VI-B): whether the leaf is gone, and the images' NCC."""
        if before is None:
            return None
        after = await self._look_at(point_cm)
        if after is None or after.shape != before.shape:
            return {"checked": False, "reason": "no comparable on-board image after the cut"}
        h, w = before.shape[:2]
        half = h // 6
        region = (slice(h // 2 - half, h // 2 + half), slice(w // 2 - half, w // 2 + half))
        check = check_cut(before[region], after[region])
        return {"checked": True, "leaf_gone": check.leaf_gone, "ncc": round(check.ncc, 4)}

    async def _servo(self, day: int, cut: PlannedPrune
                     ) -> tuple[tuple[float, float] | None, dict[str, Any]]:
        """Visual servoing (seed paper VI-B): bring the on-board camera over the planned
        point by NCC against the day's overhead image. The point to cut at (the converged
        command; on failure what `perception.servo_failure` says: None to skip, the
        operator's correction, or the planned point) and what happened."""
        garden = self.garden
        if self.onboard is None or self.onboard_model is None:
            return cut.point_cm, {"used": False, "reason": "servoing is off"}
        sensing = self.sensing.sensing
        if sensing is None or sensing.day != day:
            return cut.point_cm, {"used": False, "reason": "no overhead image of the day"}
        half = garden.config.garden.half
        garden.report.set_action("servoing", cut.plant)
        if self._localiser is None or self._localiser[0] is not sensing:
            self._localiser = (sensing, await garden.worker.run(
                "localiser", Localiser, sensing.image_bgr, sensing.px_per_cm,
                self.onboard_model))
        localiser = self._localiser[1]
        head: list[tuple[float, float]] = []
        onboard = self.onboard

        bed = garden.placement.bed

        async def move(point_cm: tuple[float, float]) -> None:
            if not bed.contains(*point_cm):  # the servoing may not lead off the bed half
                raise StepRefused(f"point ({point_cm[0]:.1f}, {point_cm[1]:.1f}) cm is"
                                  f" outside the bed half (0-{bed.width_cm:g} x"
                                  f" 0-{bed.height_cm:g} cm)")
            await garden.machinery.travel_over(point_cm, half=half)
            head[:] = [point_cm]

        async def look() -> Any:
            image = (await onboard.capture()).image_bgr
            self._onboard_seen = (head[0], image) if head else None
            return image

        try:
            result = await garden.tool_step(servo_to(cut.point_cm, cut.point_cm, move, look,
                                                     localiser.localise))
            detail: dict[str, Any] = {"used": True, **result.to_dict()}
        except CameraError as exc:
            garden.report.error("servo", f"{cut.plant}: on-board camera: {exc}", day)
            result, detail = None, {"used": True, "converged": False, "reason": str(exc)}
        if result is not None and result.converged:
            commanded = (float(result.commanded_cm[0]), float(result.commanded_cm[1]))
            if math.dist(commanded, cut.center_cm) > 0.1:
                return commanded, detail
            detail["reason"] = "converged onto the plant's centre: no direction to cut"
        policy = garden.config.perception.servo_failure
        garden.report.event("servo failed", day=day, plant=cut.plant, reason=detail["reason"],
                            then=policy)
        if policy == "planned":
            detail["decision"] = "cut at the planned point"
            return cut.point_cm, detail
        if policy == "operator":
            corrected = await self.operator.wait_for_correction(day, cut, str(detail["reason"]))
            detail["decision"] = (f"operator: cut at {list(corrected)}" if corrected
                                  else "operator: skip")
            return corrected, detail
        detail["decision"] = "skip (servo_failure = skip)"
        return None, detail


def _write_png(path: Path, image: np.ndarray) -> bool:
    path.parent.mkdir(parents=True, exist_ok=True)
    return bool(cv2.imwrite(str(path), image))

