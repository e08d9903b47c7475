"""Structured records of the tool sequences: every step with its timing and details.

A record is plain data (frozen dataclasses, `to_dict()` for JSON): what the application
stores and reports, and what `polyprune hw ...` prints. Times are seconds from the start
of the sequence (monotonic clock); `started_at` is the wall-clock start (UTC, ISO 8601).
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import dataclasses
import datetime
import logging
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any, Literal

Outcome = Literal["done", "failed", "cancelled", "estopped"]

# Who watches the steps as they end in this context: `observer(what, step)`. The bring-up
# commands (`polyprune hw ...`) print each step with it; the service sets none.
STEP_OBSERVER: contextvars.ContextVar[Callable[[str, StepRecord], None] | None] = \
    contextvars.ContextVar("step_observer", default=None)

# Who records the steps as they happen in this context, awaited: `hook(step, "start", None,
# detail)` before the step's block runs (a failure stops the sequence before the step
# acts) and `hook(step, "end", ok, detail)` after it. The service journals a cut's steps
# with it, so a restart knows how far a cut got.
StepHook = Callable[[str, str, bool | None, dict[str, Any]], Awaitable[None]]
STEP_HOOK: contextvars.ContextVar[StepHook | None] = contextvars.ContextVar("step_hook",
                                                                          default=None)


class _JsonRecord:
    """A dataclass record that turns into JSON-ready data."""

    def to_dict(self) -> dict[str, Any]:
        """The record as JSON-ready data."""
        return dataclasses.asdict(self)  # type: ignore[call-overload]


@dataclass(frozen=True)
class StepRecord:
    """One step: `name`, start and duration (s), `ok`, details (units in the keys)."""

    name: str
    started_s: float
    duration_s: float
    ok: bool
    detail: dict[str, Any] = field(default_factory=dict)
    error: str | None = None


@dataclass(frozen=True)
class PruneRecord(_JsonRecord):
    """One prune: inputs, what was measured and chosen, every step, the outcome."""

    tool: str
    variant: str | None
    half: str
    plant_center_cm: tuple[float, float]
    point_cm: tuple[float, float]
    point_mm: tuple[float, float]
    started_at: str
    duration_s: float
    outcome: Outcome
    steps: tuple[StepRecord, ...]
    depth_cm: float | None = None
    depth_raw: float | None = None
    z_measure_mm: float | None = None
    cut_angle_deg: float | None = None
    servo_angle_deg: float | None = None
    orthogonality_deg: float | None = None
    z_cut_mm: float | None = None
    clamped_at_soil: bool = False
    error: str | None = None


@dataclass(frozen=True)
class PlantDose:
    """Water given to one plant."""

    plant: str
    center_cm: tuple[float, float]
    dose_ml: float
    open_s: float


@dataclass(frozen=True)
class IrrigationRecord(_JsonRecord):
    """One irrigation round: the visiting order, the doses, every step, the outcome."""

    half: str
    order: tuple[str, ...]
    doses: tuple[PlantDose, ...]
    total_ml: float
    path_mm: float
    started_at: str
    duration_s: float
    outcome: Outcome
    steps: tuple[StepRecord, ...]
    error: str | None = None


@dataclass(frozen=True)
class PartRecord(_JsonRecord):
    """One bring-up exercise of a part (`polyprune hw ...`): its steps and outcome."""

    part: str
    started_at: str
    duration_s: float
    outcome: Outcome
    steps: tuple[StepRecord, ...]
    error: str | None = None


class StepLog:
    """Collects StepRecords and logs each step on `logger` as it ends."""

    def __init__(self, logger: logging.Logger, what: str) -> None:
        self.logger = logger
        self.what = what
        self.t0 = time.monotonic()
        self.started_at = datetime.datetime.now(datetime.UTC).isoformat(timespec="milliseconds")
        self.steps: list[StepRecord] = []
        self.current: str | None = None

    def elapsed_s(self) -> float:
        """Seconds since the sequence started."""
        return time.monotonic() - self.t0

    @contextlib.asynccontextmanager
    async def step(self, name: str, **detail: Any) -> AsyncIterator[dict[str, Any]]:
        """Time the block as step `name`; the yielded dict takes details to record."""
        hook = STEP_HOOK.get()
        self.current = name
        if hook is not None:
            await hook(name, "start", None, dict(detail))
        start = self.elapsed_s()
        try:
            yield detail
        except BaseException as exc:
            self._add(StepRecord(name, start, self.elapsed_s() - start, False, detail,
                                 f"{type(exc).__name__}: {exc}"))
            self.logger.warning("%s: step %s failed after %.2f s: %s", self.what, name,
                                self.elapsed_s() - start, exc)
            await self._hook_end(hook, name, False, detail)
            raise
        self._add(StepRecord(name, start, self.elapsed_s() - start, True, detail))
        await self._hook_end(hook, name, True, detail)
        self.current = None
        self.logger.info("%s: %s %s (%.2f s)", self.what, name, detail or "",
                         self.elapsed_s() - start)

    async def _hook_end(self, hook: StepHook | None, name: str, ok: bool,
                        detail: dict[str, Any]) -> None:
        if hook is None:
            return
        try:  # shielded: a cancellation meanwhile still lets the record land
            await asyncio.shield(hook(name, "end", ok, dict(detail)))
        except Exception:
            self.logger.exception("recording the end of step %s failed", name)

    def _add(self, step: StepRecord) -> None:
        self.steps.append(step)
        observer = STEP_OBSERVER.get()
        if observer is not None:
            try:
                observer(self.what, step)
            except Exception:
                self.logger.exception("step observer failed")
