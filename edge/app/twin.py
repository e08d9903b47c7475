"""The digital twin's garden for `camera.source = "twin"`: the growth simulator, stepped to
the cycle day, rendered by the twin camera, and cut where the tools cut.

All its methods take a lock: the simulator is not thread-safe, and it is called from the
worker thread (stepping, rendering) and the loop (cuts are cheap).
"""

from __future__ import annotations

import threading

import numpy as np

from drivers.sim import GardenAppearance, OnboardCamera, render_onboard, render_overhead
from edge.garden.sim import GardenSimulator
from edge.garden.state import GardenState, Placement
from edge.garden.types import ParameterSet


class TwinGarden:
    """A simulated garden of `placement`; `seed` fixes plants, soil and looks."""

    def __init__(self, placement: Placement, params: ParameterSet, *, seed: int = 0,
                 px_per_cm: float = 4.0) -> None:
        self.sim = GardenSimulator(placement, params, seed)
        self.appearance = GardenAppearance(seed=seed)
        self.px_per_cm = px_per_cm
        self.day_of_view = 0
        self._lock = threading.Lock()

    def advance_to(self, day: int) -> GardenState:
        """Grow the garden up to cycle day `day` (never backwards); the true state."""
        with self._lock:
            while self.sim.day < day:
                self.sim.step()
            return self.sim.state()

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """(image_bgr, labels) of the garden as it is now."""
        with self._lock:
            state = self.sim.state()
            frame = render_overhead(state, self.appearance, px_per_cm=self.px_per_cm)
        return frame.image_bgr, frame.labels

    def onboard(self, camera: OnboardCamera, x_cm: float, y_cm: float) -> np.ndarray:
        """What the on-board camera over (x_cm, y_cm) sees now (BGR)."""
        with self._lock:
            state = self.sim.state()
            frame = render_overhead(state, self.appearance, px_per_cm=self.px_per_cm)
        return render_onboard(frame, camera, x_cm, y_cm).image_bgr

    def cut(self, plant_id: str, rate: float) -> float:
        """The tools cut `plant_id` back by `rate`; its new radius, cm."""
        with self._lock:
            radius = self.sim.prune(plant_id, rate=rate)
            self.sim.refresh_canopy()
            return radius

    def truth(self) -> GardenState:
        """The simulator's state now."""
        with self._lock:
            return self.sim.state()
