"""The firmware's speed profile: how long a move takes and where an axis is meanwhile.

Each axis moves on its own (the firmware does not coordinate axes). Its speed ramps up
linearly *in position* from the minimum speed, over `ramp_steps` steps, to the maximum
speed, cruises, and ramps down symmetrically; a move shorter than two ramps peaks below
the maximum speed. With speed v(s) = v_min + (v_max - v_min) * s / ramp, the time to ramp
over s steps is k * ln(v(s) / v_min) with k = ramp / (v_max - v_min).

With the defaults (400 steps/s, 50 steps/s, 300 steps) this gives the reference figures:
50 steps in 0.79 s, and (n - 600) / 400 s + 3.57 s for n > 600 steps. The firmware adds
about 0.1 s before stepping and 0.2 s after it (MOVE_START_S, MOVE_END_S).

Times here are firmware seconds; an emulator running at a time scale divides them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from drivers.farmbot import params as P

MOVE_START_S = 0.1  # from R81 at the start of a move to the first step
MOVE_END_S = 0.2  # from the last step to R02 (two pauses of 0.1 s around the final reports)
PHASE_ACCELERATE, PHASE_CRUISE, PHASE_DECELERATE = 2, 3, 4


@dataclass(frozen=True)
class AxisProfile:
    """One axis's move of `distance_steps` (>= 0) with the firmware's ramp.

    Speeds in steps/s; `max_speed_steps_s` below the minimum is raised to the minimum.
    """

    distance_steps: float
    min_speed_steps_s: float
    max_speed_steps_s: float
    ramp_steps: float

    def __post_init__(self) -> None:
        if self.distance_steps < 0:
            raise ValueError("distance_steps must be >= 0")
        if self.min_speed_steps_s <= 0:
            raise ValueError("min_speed_steps_s must be > 0")

    @property
    def _v_max(self) -> float:
        return max(self.max_speed_steps_s, self.min_speed_steps_s)

    @property
    def _constant(self) -> bool:
        return self._v_max == self.min_speed_steps_s or self.ramp_steps <= 0

    @property
    def _k(self) -> float:
        return self.ramp_steps / (self._v_max - self.min_speed_steps_s)

    @property
    def ramp_length_steps(self) -> float:
        """Steps spent accelerating (and as many decelerating)."""
        if self._constant:
            return 0.0
        return min(self.ramp_steps, self.distance_steps / 2)

    @property
    def peak_speed_steps_s(self) -> float:
        """The highest speed reached, steps/s."""
        if self._constant:
            return self.min_speed_steps_s
        slope = (self._v_max - self.min_speed_steps_s) / self.ramp_steps
        return self.min_speed_steps_s + slope * self.ramp_length_steps

    @property
    def ramp_s(self) -> float:
        """Time spent accelerating (and as long decelerating), s."""
        if self._constant:
            return 0.0
        return self._k * math.log(self.peak_speed_steps_s / self.min_speed_steps_s)

    @property
    def cruise_s(self) -> float:
        """Time at the peak speed, s."""
        cruise_steps = self.distance_steps - 2 * self.ramp_length_steps
        return cruise_steps / self.peak_speed_steps_s

    @property
    def duration_s(self) -> float:
        """Time from the first step to the last, s."""
        return 2 * self.ramp_s + self.cruise_s

    def _ramp_steps_at(self, t_s: float) -> float:
        v = self.min_speed_steps_s * math.exp(t_s / self._k)
        return (v - self.min_speed_steps_s) * self._k

    def steps_at(self, t_s: float) -> float:
        """Steps done `t_s` seconds after the first step (0 .. distance_steps)."""
        if t_s <= 0 or self.distance_steps == 0:
            return 0.0
        total = self.duration_s
        if t_s >= total:
            return self.distance_steps
        if self._constant:
            return min(self.distance_steps, t_s * self.min_speed_steps_s)
        if t_s <= self.ramp_s:
            return min(self._ramp_steps_at(t_s), self.ramp_length_steps)
        if t_s <= self.ramp_s + self.cruise_s:
            return self.ramp_length_steps + (t_s - self.ramp_s) * self.peak_speed_steps_s
        remaining = self._ramp_steps_at(total - t_s)
        return max(self.distance_steps - remaining, self.distance_steps - self.ramp_length_steps)

    def time_at(self, steps: float) -> float:
        """Seconds after the first step at which `steps` steps are done (inverse of steps_at)."""
        steps = min(max(steps, 0.0), self.distance_steps)
        if self._constant:
            return steps / self.min_speed_steps_s
        v_min, k = self.min_speed_steps_s, self._k
        ramp = self.ramp_length_steps
        if steps <= ramp:
            return k * math.log((v_min + steps / k) / v_min)
        if steps <= self.distance_steps - ramp:
            return self.ramp_s + (steps - ramp) / self.peak_speed_steps_s
        remaining = self.distance_steps - steps
        return self.duration_s - k * math.log((v_min + remaining / k) / v_min)

    def phases(self) -> list[tuple[float, int]]:
        """(time_s, R05 state) changes after the first step: 2, then 3 if it cruises, then 4."""
        if self.distance_steps == 0:
            return []
        changes = [(0.0, PHASE_ACCELERATE)]
        if self.cruise_s > 1e-9:
            changes.append((self.ramp_s, PHASE_CRUISE))
        changes.append((self.ramp_s + self.cruise_s, PHASE_DECELERATE))
        return changes


def axis_profile(
    values: Mapping[int, int],
    axis: str,
    distance_steps: float,
    *,
    max_speed_steps_s: float | None = None,
    going_up: bool = False,
) -> AxisProfile:
    """The profile of a move of `axis` over `distance_steps` with parameters `values`.

    `max_speed_steps_s` is the G00 A/B/C speed (used only when 0 < it < the axis's maximum);
    `going_up` selects the Z2 parameters (44, 64, 74) for Z moves towards home, which is how
    the emulator reads them (the defaults are equal, so the choice only shows once changed).
    """
    if axis == "z" and going_up:
        ramp, v_min, v_max = values[P.STEPS_ACC_DEC_Z2], values[P.MIN_SPD_Z2], values[P.MAX_SPD_Z2]
    else:
        ramp = values[P.axis_param(P.STEPS_ACC_DEC_X, axis)]
        v_min = values[P.axis_param(P.MIN_SPD_X, axis)]
        v_max = values[P.axis_param(P.MAX_SPD_X, axis)]
    if max_speed_steps_s is not None and 0 < max_speed_steps_s < v_max:
        v_max = max_speed_steps_s
    return AxisProfile(abs(distance_steps), max(v_min, 1), v_max, ramp)


def move_duration_s(profiles: Iterable[AxisProfile]) -> float:
    """Firmware time from R01 to R02 of a move whose axes have these profiles, s."""
    return MOVE_START_S + max((p.duration_s for p in profiles), default=0.0) + MOVE_END_S
