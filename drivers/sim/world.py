"""The digital twin's world for one bed half: plants that grow by the simulator, take the
water the nozzle gives them, and lose the leaves a tool reaches.

`GardenWorld` is what the twin cameras look at and what the emulated tools act on
(`drivers.sim.hookup` wires it to the firmware emulator's pins and motion):

- Growth: each `advance_to(day)` steps the growth simulator one day at a time. A step uses
  the water the nozzle delivered since the previous step (`water(point, mL)`, spread
  around where the nozzle was), or the protocol's dose at every seed when the world is
  watered by `"protocol"` (no tools behind it, or growing a garden up to a start day).
- Views: the overhead frame (`frame()`, rendered once per change) and the on-board
  camera (`onboard()`), drawn from its own pose and light, not from the overhead frame.
- Cuts: `cut(tool, point_cm, tip_height_cm)` removes, from every visible plant taller than
  the tool's tip there, the leaves whose blade passes within the tool's reach of the point
  (a severed leaf is lost whole), each with the tool's probability (a miss: the leaf is
  pushed aside). A cut that
  lands beside the plant it was meant for misses it, or hurts the neighbour there. Each
  plant that lost leaves is cut back in the simulator to the disk of the canopy it keeps:
  r' = r * sqrt(1 - removed blade area / drawn blade area). A new leaf grows in the place
  of a cut one `regrow_days` (10) later; the simulator regrows the radius meanwhile,
  except after a torn cut: a plant that lost a leaf to the rotary pruner does not grow for
  the cut model's `recovery_days` (10; the shears' 0). The simulator's own rotary cut
  (`edge.garden.cuts`) is this cut's average, measured by `tools/measure_rotary_cut.py`.
- The tools' difference (seed paper section VIII, Table I): the rotary pruner's spinning
  blades reach 4 cm around the tip and take a reached leaf 80 % of the time (it completes
  more cuts, and takes neighbouring leaves too); the shears' jaws reach 2 cm and take a
  reached leaf 70 % of the time (cleaner, more often pushing the leaf away). Pass other
  `CutModel`s to change it.

All methods take a lock: the app calls them from its worker thread (growth, rendering)
and the emulator's loop (cuts, water).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from drivers.sim.appearance import GardenAppearance
from drivers.sim.camera import OnboardCamera
from drivers.sim.onboard import CaptureConditions, render_onboard_view
from drivers.sim.render import OverheadFrame, render_overhead
from edge.garden.cuts import (
    DEFAULT_CUT_MODELS,
    LEAF_REGROW_DAYS,
    CutModel,
    plants_in_reach,
)
from edge.garden.metrics import GardenMetrics, metrics_from_labels
from edge.garden.sim import GardenSimulator, Irrigation
from edge.garden.state import GardenState, Placement
from edge.garden.types import ParameterSet

Watering = Literal["tools", "protocol"]


@dataclass(frozen=True)
class PlantCut:
    """What one cut did to one plant: leaves reached and taken, radius before and after."""

    plant_id: str
    reached: tuple[int, ...]
    taken: tuple[int, ...]
    radius_before_cm: float
    radius_after_cm: float


@dataclass(frozen=True)
class WorldCut:
    """One cut in the world: where, how low, and what it did to each plant it reached."""

    day: int
    tool: str
    point_cm: tuple[float, float]
    tip_height_cm: float
    canopy_height_cm: float
    plants: tuple[PlantCut, ...] = field(default=())

    def taken_from(self, plant_id: str) -> int:
        """How many leaves the cut took from `plant_id`."""
        return sum(len(p.taken) for p in self.plants if p.plant_id == plant_id)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready data."""
        return {"day": self.day, "tool": self.tool, "point_cm": list(self.point_cm),
                "tip_height_cm": round(self.tip_height_cm, 2),
                "canopy_height_cm": round(self.canopy_height_cm, 2),
                "plants": [{"plant": p.plant_id, "reached": len(p.reached),
                            "taken": len(p.taken),
                            "radius_before_cm": round(p.radius_before_cm, 2),
                            "radius_after_cm": round(p.radius_after_cm, 2)}
                           for p in self.plants]}


@dataclass(frozen=True)
class WorldDose:
    """Water the nozzle gave: where (bed cm), how much (mL), before which simulated day."""

    day: int
    point_cm: tuple[float, float]
    dose_ml: float


def _distance_to_blade_cm(polygons: tuple[np.ndarray, ...], point: tuple[float, float]) -> float:
    """How far `point` is from the leaf's blade (0 on or inside it), cm."""
    best = math.inf
    for polygon in polygons:
        contour = np.asarray(polygon, np.float32).reshape(-1, 1, 2)
        if len(contour) < 3:
            continue
        signed = cv2.pointPolygonTest(contour, (float(point[0]), float(point[1])), True)
        best = min(best, max(0.0, -float(signed)))
    return best


def _blade_area_cm2(polygons: tuple[np.ndarray, ...]) -> float:
    return float(sum(abs(cv2.contourArea(np.asarray(p, np.float32))) for p in polygons))


class GardenWorld:
    """The simulated garden of one bed half (see the module docstring).

    `seed` fixes germination and the cuts' chances, and the looks unless `looks_seed` is
    given; `px_per_cm` is the overhead camera's scale; `watering` says where the water
    comes from.
    """

    def __init__(self, placement: Placement, params: ParameterSet, *, seed: int = 0,
                 looks_seed: int | None = None, px_per_cm: float = 4.0,
                 watering: Watering = "tools",
                 cut_models: Mapping[str, CutModel] | None = None,
                 regrow_days: int | None = LEAF_REGROW_DAYS) -> None:
        if watering not in ("tools", "protocol"):
            raise ValueError(f"watering must be 'tools' or 'protocol', got {watering!r}")
        self.placement = placement
        self.params = params
        self.sim = GardenSimulator(placement, params, seed)
        self.appearance = GardenAppearance(seed=seed if looks_seed is None else looks_seed,
                                           regrow_days=regrow_days)
        self.px_per_cm = px_per_cm
        self.watering: Watering = watering
        self.cut_models = dict(cut_models or DEFAULT_CUT_MODELS)
        self.cuts: list[WorldCut] = []
        self.doses: list[WorldDose] = []
        # the true garden at the end of each simulated day (before that day's cuts): its
        # state and the metrics of its disks (the simulator's 1 cm canopy)
        self.history: dict[int, tuple[GardenState, GardenMetrics]] = {}
        # the metrics of the exact label map of each day's first overhead render (what the
        # camera saw: leaves, not disks)
        self.seen: dict[int, GardenMetrics] = {}
        self._pending: list[Irrigation] = []
        self._rng = np.random.default_rng([seed, 7919])
        self._version = 0
        self._captures = 0  # on-board captures so far: each draws its own conditions
        self._frame: tuple[tuple[int, int], OverheadFrame] | None = None
        self._lock = threading.RLock()

    # -- growth and water ------------------------------------------------------------------

    @property
    def day(self) -> int:
        """The simulated day the garden has grown to."""
        return self.sim.day

    def grow_to(self, day: int) -> GardenState:
        """Grow to `day` with the protocol's watering (a dose at every seed each day), as a
        garden does before the service takes it over; the true state."""
        with self._lock:
            while self.sim.day < day:
                self.sim.step()
                self._record_day()
            self._version += 1
            return self.sim.state()

    def _record_day(self) -> None:
        self.history[self.sim.day] = (self.sim.state(), self.sim.metrics())

    def advance_to(self, day: int) -> GardenState:
        """Grow up to cycle day `day` (never backwards); the true state. Each day's step
        uses the water given since the previous step (see `watering`)."""
        with self._lock:
            while self.sim.day < day:
                if self.watering == "protocol":
                    self.sim.step()
                else:
                    doses, self._pending = self._pending, []
                    self.sim.step(doses)
                self._record_day()
                self._version += 1
            return self.sim.state()

    def water(self, point_cm: tuple[float, float], dose_ml: float) -> WorldDose:
        """The nozzle gave `dose_ml` mL at `point_cm` (bed cm): it soaks in at the next step.
        Water outside the bed is lost (recorded, not given)."""
        if not (math.isfinite(dose_ml) and dose_ml >= 0):
            raise ValueError(f"a dose must be a finite number of mL >= 0, got {dose_ml}")
        x, y = float(point_cm[0]), float(point_cm[1])
        with self._lock:
            dose = WorldDose(self.sim.day + 1, (x, y), float(dose_ml))
            self.doses.append(dose)
            if self.placement.bed.contains(x, y) and dose_ml > 0:
                self._pending.append(Irrigation(x, y, float(dose_ml)))
            return dose

    def water_given_ml(self, day: int) -> float:
        """The water the nozzle gave for simulated day `day`, mL."""
        with self._lock:
            return sum(d.dose_ml for d in self.doses if d.day == day)

    # -- cuts --------------------------------------------------------------------------------

    def canopy_height_cm(self, point_cm: tuple[float, float]) -> float:
        """Height of the tallest visible plant over `point_cm` (0: soil), cm."""
        with self._lock:
            return self.sim.state().canopy_height_cm(point_cm)

    def cut(self, tool: str, point_cm: tuple[float, float], tip_height_cm: float) -> WorldCut:
        """A tool's tip went down to `tip_height_cm` above the soil at `point_cm` (bed cm)
        and cut there; what it took from each plant."""
        model = self.cut_models.get(tool)
        if model is None:
            raise ValueError(f"no cut model for tool {tool!r}: known {sorted(self.cut_models)}")
        point = (float(point_cm[0]), float(point_cm[1]))
        with self._lock:
            state = self.sim.state()
            canopy = state.canopy_height_cm(point)
            touched: list[PlantCut] = []
            for pid in plants_in_reach(state, point, model.reach_cm, tip_height_cm):
                disk = state.disks[pid]
                leaves = self.appearance.drawn_leaves(state, pid)
                reached = [leaf for leaf in leaves
                           if _distance_to_blade_cm(leaf.blades, point) <= model.reach_cm]
                if not reached:
                    continue
                taken = [leaf for leaf in reached if self._rng.random() < model.take_probability]
                before = disk.radius_cm
                after = before
                if taken:
                    total = sum(_blade_area_cm2(leaf.blades) for leaf in leaves)
                    lost = sum(_blade_area_cm2(leaf.blades) for leaf in taken)
                    kept = max(0.0, 1.0 - lost / total) if total > 0 else 1.0
                    self.appearance.remove(state, pid, point, model.reach_cm,
                                           [leaf.leaf_id for leaf in taken])
                    after = self.sim.prune(pid, radius_cm=before * math.sqrt(kept),
                                           recovery_days=model.recovery_days)
                touched.append(PlantCut(pid, tuple(leaf.leaf_id for leaf in reached),
                                        tuple(leaf.leaf_id for leaf in taken), before, after))
            if any(t.taken for t in touched):
                self.sim.refresh_canopy()
                self._version += 1
            record = WorldCut(state.day, tool, point, float(tip_height_cm), canopy,
                              tuple(touched))
            self.cuts.append(record)
            return record

    # -- views ---------------------------------------------------------------------------

    def frame(self) -> OverheadFrame:
        """The overhead frame of the garden as it is now (rendered once per change)."""
        with self._lock:
            key = (self.sim.day, self._version)
            if self._frame is None or self._frame[0] != key:
                frame = render_overhead(self.sim.state(), self.appearance,
                                        px_per_cm=self.px_per_cm)
                self._frame = (key, frame)
                if self.sim.day not in self.seen:
                    self.seen[self.sim.day] = metrics_from_labels(frame.labels,
                                                                  self.placement.type_names)
            return self._frame[1]

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """(image_bgr, labels) of the garden as it is now."""
        frame = self.frame()
        return frame.image_bgr, frame.labels

    def onboard(self, camera: OnboardCamera, x_cm: float, y_cm: float) -> np.ndarray:
        """What the on-board camera believed to be over (x_cm, y_cm) sees now (BGR): drawn
        from its own pose under the capture's own conditions (drivers.sim.onboard), each
        capture of a day its own exposure, noise and pose error."""
        with self._lock:
            self._captures += 1
            day = self.sim.day
            conditions = CaptureConditions.draw(self.appearance.seed, day, self._captures)
            return render_onboard_view(self.sim.state(), self.appearance, camera, x_cm, y_cm,
                                       conditions=conditions,
                                       soil_px_per_cm=self.px_per_cm).image_bgr

    def truth(self) -> GardenState:
        """The simulator's state now."""
        with self._lock:
            return self.sim.state()

    def metrics(self) -> GardenMetrics:
        """The true coverage and diversity now."""
        with self._lock:
            return self.sim.metrics()
