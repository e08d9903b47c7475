"""The depth sensor: a Sharp infrared distance sensor on an analog input, with its calibration.

A Sharp sensor's output falls roughly as the inverse of the distance, so the calibration
fits the straight line 1 / distance = a * raw + b to the measured (raw, cm) pairs (least
squares on 1 / cm) and converts with distance = 1 / (a * raw + b). With the reference
pairs (688 -> 10, 368 -> 20, 285 -> 30, 240 -> 40, 199 -> 50 cm) the worst pair is off by
about 2.2 cm. A reading whose distance falls outside the valid range, or for which the
curve has no positive distance, raises DepthOutOfRange naming the raw value.

Example::

    sensor = DepthSensor(analog_input, DepthConfig())
    reading = await sensor.measure()   # DepthReading(cm=..., raw=..., samples=(...))
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass

import numpy as np

from drivers.tools.config import DepthConfig
from drivers.tools.errors import DepthOutOfRange, ToolConfigError
from drivers.tools.outputs import AnalogInput


@dataclass(frozen=True)
class DepthCalibration:
    """distance_cm = 1 / (a_per_raw * raw + b): fitted to (raw, cm) pairs."""

    a_per_raw: float
    b: float
    max_error_cm: float

    @classmethod
    def fit(cls, pairs: list[tuple[int, float]], max_error_cm: float = 5.0) -> DepthCalibration:
        """Least-squares fit of 1 / cm against raw; ToolConfigError for an unusable set."""
        if len(pairs) < 2 or len({raw for raw, _ in pairs}) < 2:
            raise ToolConfigError("depth calibration needs two or more different raw readings")
        raw = np.array([p[0] for p in pairs], dtype=float)
        cm = np.array([p[1] for p in pairs], dtype=float)
        if np.any(cm <= 0):
            raise ToolConfigError("depth calibration distances must be > 0 cm")
        a, b = np.polyfit(raw, 1.0 / cm, 1)
        if not a > 0:
            raise ToolConfigError(
                "depth calibration: the readings do not fall as the distance grows (a Sharp "
                f"sensor's do): pairs {pairs}"
            )
        fitted = cls(float(a), float(b), 0.0)
        errors = [abs(fitted.raw_to_cm(r) - c) for r, c in pairs]
        worst = int(np.argmax(errors))
        if errors[worst] > max_error_cm:
            raise ToolConfigError(
                f"depth calibration: pair {pairs[worst]} is {errors[worst]:.1f} cm off the "
                f"fitted curve (allowed {max_error_cm} cm): check the pair or the sensor"
            )
        return cls(float(a), float(b), float(max(errors)))

    def raw_to_cm(self, raw: float) -> float:
        """The distance for a raw reading, cm (inf when the curve has none)."""
        denominator = self.a_per_raw * raw + self.b
        return 1.0 / denominator if denominator > 0 else float("inf")

    def cm_to_raw(self, cm: float) -> float:
        """The raw reading the curve expects at `cm` (for emulated sensors and checks)."""
        if not cm > 0:
            raise ValueError(f"distance {cm} cm must be > 0")
        return (1.0 / cm - self.b) / self.a_per_raw


@dataclass(frozen=True)
class DepthReading:
    """One measurement: distance to the canopy `cm`, the median `raw`, every sample."""

    cm: float
    raw: float
    samples: tuple[int, ...]


class DepthSensor:
    """The Sharp sensor on `analog` with the calibration and valid range of `config`."""

    def __init__(self, analog: AnalogInput, config: DepthConfig) -> None:
        self.analog = analog
        self.config = config
        self.calibration = DepthCalibration.fit(list(config.calibration), config.max_fit_error_cm)

    def convert(self, raw: float) -> float:
        """Raw reading -> cm within the valid range; DepthOutOfRange otherwise."""
        cm = self.calibration.raw_to_cm(raw)
        low, high = self.config.min_cm, self.config.max_cm
        if not low <= cm <= high:
            shown = "no distance" if cm == float("inf") else f"{cm:.1f} cm"
            raise DepthOutOfRange(
                f"depth sensor ({self.analog.where}) read {raw:g}, i.e. {shown}, outside the "
                f"valid range {low:g}-{high:g} cm: nothing below, or too close",
                raw=raw, cm=None if cm == float("inf") else cm,
            )
        return cm

    async def read_raw(self) -> tuple[float, tuple[int, ...]]:
        """`config.samples` raw readings (0-1023) and their median, with no conversion
        (commissioning measures the curve itself with them)."""
        samples = tuple([await self.analog.read_raw() for _ in range(self.config.samples)])
        return float(statistics.median(samples)), samples

    async def measure(self) -> DepthReading:
        """`config.samples` readings, their median converted to cm."""
        raw, samples = await self.read_raw()
        return DepthReading(self.convert(raw), raw, samples)
