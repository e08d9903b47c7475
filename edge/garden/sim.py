"""AlphaGardenSim's first-order growth model on a 1 cm grid, vectorised with numpy.

Per day: stage transitions, irrigation into the soil, light split among the three tallest
plants over each cell, water uptake (tallest first), growth, wilting, water stress, and
evaporation. Radii and heights in cm, water in mL (a cell of 1 cm^2 over the soil depth
holds vwc * depth mL; a plant's water is counted in vwc-cells, i.e. mL / depth), light in cell
units (a fully lit cell gives 1).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from edge.garden.metrics import GardenMetrics, metrics_from_labels
from edge.garden.state import Disk, GardenState, Placement, Stage
from edge.garden.types import ParameterSet, plant_catalog

DEFAULT_DOSE_ML = 200.0
_STAGES = (Stage.GERMINATION, Stage.GROWTH, Stage.WAITING, Stage.WILTING, Stage.DEAD)
_GERM, _GROW, _WAIT, _WILT, _DEAD = range(5)
# A visible plant always covers at least the cell its centre lies in.
_MIN_COVER_RADIUS_CM = 0.71
# AlphaGardenSim's own mechanics (parameter sets with mechanics "alphagarden"), from its
# summer-2021 garden.py: the soil gives up 1/15 of what a plant absorbs (522-578); a dose
# adds max(0, N(0.0462, 0.0054)) vwc times ring weights 31/32 (within 4 cm) down to 1/32
# (within 8 cm) (416-468); each day the 20 plants and 2 random points are watered.
AG_UPTAKE_SOIL_FRACTION = 1.0 / 15.0
AG_DOSE_GAIN_VWC = (0.0462, 0.0054)
AG_RINGS = ((4.0, 31 / 32), (5.0, 15 / 32), (6.0, 7 / 32), (7.0, 3 / 32), (8.0, 1 / 32))
AG_RANDOM_POINTS = 2
AG_RANDOM_POINT_BOUNDS_CM = ((7.0, 143.0), (15.0, 135.0))
_RING_CACHE_SIZE = 256


@dataclass(frozen=True)
class Irrigation:
    """A dose of water (mL) given by the nozzle at (x, y) cm."""

    x_cm: float
    y_cm: float
    dose_ml: float = DEFAULT_DOSE_ML


@dataclass(frozen=True)
class Cover:
    """The cells a plant covers: `mask` over the grid's box [rows, cols] (1 cm cells)."""

    rows: slice
    cols: slice
    mask: np.ndarray


class GardenSimulator:
    """One garden (bed half) growing day by day; seeded and deterministic for a seed."""

    def __init__(
        self,
        placement: Placement,
        params: ParameterSet,
        seed: int = 0,
        *,
        ample_water: bool = False,
    ) -> None:
        self.placement = placement
        self.params = params
        self.ample_water = ample_water
        self.rng = np.random.default_rng(seed)
        self.day = 0
        rng = self.rng
        plants = placement.plants
        n = len(plants)
        self.ids = tuple(p.id for p in plants)
        self._index = {pid: i for i, pid in enumerate(self.ids)}
        catalog = plant_catalog()
        self.type_label = np.array([catalog.label_id(p.type) for p in plants], dtype=np.uint8)
        c = params.constants

        def draw(pairs: Iterable[tuple[float, float]]) -> np.ndarray:
            mean, sd = np.array(list(pairs), dtype=np.float64).reshape(-1, 2).T
            return rng.normal(mean, sd) if n else np.zeros(0)

        growth = [params.growth(p.type) for p in plants]
        self.alphagarden = params.mechanics == "alphagarden"
        if self.alphagarden:  # one max radius per type, drawn once (plant_presets.py 56)
            per_type = {t: max(1.0, float(rng.normal(*params.growth(t).max_radius_cm)))
                        for t in catalog.names if t in params.types}
            self.r_max = np.array([per_type[p.type] for p in plants], dtype=np.float64)
        else:
            self.r_max = np.maximum(1.0, draw(g.max_radius_cm for g in growth))
        self.c1 = np.maximum(1e-6, draw(g.c1 for g in growth))
        germination = draw(g.germination_days for g in growth)
        maturation = draw(g.maturation_days for g in growth)
        self.germination_day = np.maximum(1, np.round(germination)).astype(np.int64)
        grow = np.trunc(maturation - germination) if self.alphagarden else np.round(
            maturation - germination)  # AlphaGardenSim: int(maturation - germination)
        self.growth_days = np.maximum(1, grow).astype(np.int64)
        self.waiting_days = np.maximum(1, np.round(draw([c.waiting_days] * n))).astype(np.int64)
        self.wilting_days = np.maximum(1, np.round(draw([c.wilting_days] * n))).astype(np.int64)
        self.stage = np.full(n, _GERM, dtype=np.int64)
        self.days_in_stage = np.zeros(n, dtype=np.int64)
        self.radius = np.zeros(n)
        self.height = np.zeros(n)
        self.wilt_factor = np.ones(n)
        self.stress_days = np.zeros(n, dtype=np.int64)
        # days a cut plant still heals before it grows again (see edge.garden.cuts)
        self.recovery_days = np.zeros(n, dtype=np.int64)
        self.center = np.array([p.seed_cm for p in plants], dtype=np.float64).reshape(n, 2)
        self.rows = round(placement.bed.height_cm)
        self.cols = round(placement.bed.width_cm)
        w = params.water
        self.vwc = np.clip(
            rng.normal(w.initial_vwc[0], w.initial_vwc[1], (self.rows, self.cols)), 0, w.max_vwc
        )
        self._yy, self._xx = np.mgrid[0 : self.rows, 0 : self.cols].astype(np.float32) + 0.5
        self._update_distances()
        self.last_owner = np.zeros((self.rows, self.cols), dtype=np.int32)
        self.last_light = np.zeros(n)
        self.last_water_vwc_cells = np.zeros(n)
        self.total_water_ml = 0.0
        self._irrigation_cache: dict[tuple[Irrigation, ...], tuple[np.ndarray, np.ndarray]] = {}
        self._ring_cache: dict[tuple[float, float],
                               tuple[slice, slice, np.ndarray, np.ndarray]] = {}

    # ----- construction from an observation -----

    @classmethod
    def from_state(
        cls,
        state: GardenState,
        params: ParameterSet,
        seed: int = 0,
        *,
        ample_water: bool = False,
    ) -> GardenSimulator:
        """A simulator at an observed state: disks and stages as given, type-mean parameters.

        Timers are placed as if each plant germinated at its type's mean germination day.
        """
        sim = cls(state.placement, params, seed, ample_water=ample_water)
        sim.day = state.day
        for i, p in enumerate(state.plants):
            g = params.growth(p.type)
            sim.r_max[i] = max(1.0, g.max_radius_cm[0])
            sim.c1[i] = g.c1[0]
            sim.germination_day[i] = max(1, round(g.germination_days[0]))
            sim.growth_days[i] = max(1, round(g.maturation_days[0] - g.germination_days[0]))
            disk = state.disks[p.id]
            sim.center[i] = disk.center_cm
            sim.radius[i] = disk.radius_cm
            sim.height[i] = state.height_cm(p.id)
            stage = _STAGES.index(state.stages[p.id])
            sim.stage[i] = stage
            start = {
                _GERM: 0,
                _GROW: sim.germination_day[i],
                _WAIT: sim.germination_day[i] + sim.growth_days[i],
                _WILT: sim.germination_day[i] + sim.growth_days[i] + sim.waiting_days[i],
            }.get(stage, state.day)
            sim.days_in_stage[i] = max(0, state.day - start)
            if stage == _WILT:
                sim._start_wilting(i)
        sim._update_distances()
        return sim

    def copy(self) -> GardenSimulator:
        """An independent copy (its own random stream continues from here)."""
        return copy.deepcopy(self)

    # ----- the day -----

    def step(self, irrigation: Sequence[Irrigation] | None = None) -> None:
        """Advance one day; `irrigation` defaults to one dose at every plant's seed."""
        if irrigation is None:
            irrigation = [Irrigation(p.seed_cm[0], p.seed_cm[1]) for p in self.placement.plants]
            if self.alphagarden:
                (x0, x1), (y0, y1) = AG_RANDOM_POINT_BOUNDS_CM
                irrigation += [Irrigation(float(self.rng.uniform(x0, x1)),
                                          float(self.rng.uniform(y0, y1)))
                               for _ in range(AG_RANDOM_POINTS)]
        self._advance_stages()
        watered = self._irrigate(irrigation)
        covers, visible = self._covers()
        light, cells = self._light(covers, visible)
        desired = self.params.constants.c2 * np.sqrt(light)
        taken = (desired.copy() if self.ample_water
                 else self._uptake(covers, visible, desired, cells))
        self._grow(light, cells, taken)
        self._stress(desired, taken)
        self._evaporate(watered)
        self.last_light, self.last_water_vwc_cells = light, taken
        self.day += 1

    def run(self, days: int) -> None:
        for _ in range(days):
            self.step()

    def _advance_stages(self) -> None:
        self.days_in_stage += 1
        day = self.day + 1
        c = self.params.constants
        for i in range(len(self.ids)):
            s = self.stage[i]
            if s == _GERM and day >= self.germination_day[i]:
                self.stage[i], self.days_in_stage[i] = _GROW, 0
                self.radius[i] = max(0.1, self.rng.normal(c.r0_cm, 0.1))
                self.height[i] = max(0.1, self.rng.normal(c.h0_cm, 0.1))
            elif s == _GROW and self.days_in_stage[i] >= self.growth_days[i]:
                self.stage[i], self.days_in_stage[i] = _WAIT, 0
            elif s == _WAIT and self.days_in_stage[i] >= self.waiting_days[i]:
                self.stage[i], self.days_in_stage[i] = _WILT, 0
                self._start_wilting(i)
            elif s == _WILT and self.days_in_stage[i] >= self.wilting_days[i]:
                self._die(i)

    def _start_wilting(self, i: int) -> None:
        final = min(self.radius[i] / 2, self.params.constants.wilt_final_radius_cm)
        if self.radius[i] > 0 and final < self.radius[i]:
            self.wilt_factor[i] = (final / self.radius[i]) ** (1.0 / self.wilting_days[i])
        else:
            self.wilt_factor[i] = 1.0

    def _die(self, i: int) -> None:
        self.stage[i], self.days_in_stage[i] = _DEAD, 0
        self.radius[i] = 0.0

    def _irrigate(self, irrigation: Sequence[Irrigation]) -> np.ndarray:
        if self.alphagarden:
            return self._irrigate_alphagarden(irrigation)
        w = self.params.water
        key = tuple(irrigation)
        cached = self._irrigation_cache.get(key)
        if cached is None:
            cached = self._irrigation_pattern(irrigation)
            self._irrigation_cache[key] = cached
        added_vwc, watered = cached
        self.total_water_ml += sum(max(0.0, d.dose_ml) for d in irrigation)
        self.vwc = np.minimum(self.vwc + added_vwc, w.max_vwc)
        return watered

    def _irrigate_alphagarden(self, irrigation: Sequence[Irrigation]) -> np.ndarray:
        """AlphaGardenSim's dose: a random gain times ring weights, wherever the dose is
        given (its mL only count in total_water_ml); the cells it wet."""
        w = self.params.water
        watered = np.zeros((self.rows, self.cols), dtype=bool)
        for dose in irrigation:
            if dose.dose_ml <= 0:
                continue
            rows, cols, weights, wet = self._rings(dose.x_cm, dose.y_cm)
            gain = max(0.0, float(self.rng.normal(*AG_DOSE_GAIN_VWC)))
            box = self.vwc[rows, cols]
            np.minimum(box + gain * weights, w.max_vwc, out=box)
            watered[rows, cols] |= wet
            self.total_water_ml += dose.dose_ml
        return watered

    def _rings(self, x_cm: float, y_cm: float) -> tuple[slice, slice, np.ndarray, np.ndarray]:
        """The ring weights of a dose at (x, y) cm over their box [rows, cols] of the grid
        (outside it a dose adds nothing), and the cells they wet."""
        key = (x_cm, y_cm)
        cached = self._ring_cache.get(key)
        if cached is not None:
            return cached
        reach = AG_RINGS[-1][0]
        rows = slice(max(0, math.floor(y_cm - reach)),
                     min(self.rows, math.ceil(y_cm + reach) + 1))
        cols = slice(max(0, math.floor(x_cm - reach)),
                     min(self.cols, math.ceil(x_cm + reach) + 1))
        d = np.hypot(self._xx[rows, cols] - x_cm, self._yy[rows, cols] - y_cm)
        weights = np.zeros(d.shape)
        for radius, weight in reversed(AG_RINGS):
            weights[d <= radius] = weight
        if len(self._ring_cache) >= _RING_CACHE_SIZE:  # the random points rarely repeat
            self._ring_cache.clear()
        self._ring_cache[key] = cached = (rows, cols, weights, weights > 0)
        return cached

    def _irrigation_pattern(
        self, irrigation: Sequence[Irrigation]
    ) -> tuple[np.ndarray, np.ndarray]:
        """The vwc added per cell by these doses, and which cells they wet."""
        w = self.params.water
        added_ml = np.zeros((self.rows, self.cols), dtype=np.float64)
        r_out, r_in = w.irrigation_outer_radius_cm, w.irrigation_inner_radius_cm
        span = max(r_out - r_in, 1e-9)
        for dose in irrigation:
            if dose.dose_ml <= 0:
                continue
            d = np.hypot(self._xx - dose.x_cm, self._yy - dose.y_cm)
            # inner rings get more: weight 2 inside r_in, falling linearly to 1 at r_out
            weight = np.where(d <= r_in, 2.0, np.where(d <= r_out, 1.0 + (r_out - d) / span, 0.0))
            total = weight.sum()
            if total > 0:
                added_ml += weight * (dose.dose_ml / total)
        if w.lateral_spread_cm > 0 and added_ml.any():
            import cv2  # here: OpenCV costs `polyprune sim` a tenth of its start-up

            added_ml = cv2.GaussianBlur(added_ml, (0, 0), w.lateral_spread_cm,
                                        borderType=cv2.BORDER_REFLECT)
        return added_ml / w.soil_depth_cm, added_ml > 1e-6

    def _covers(self) -> tuple[list[Cover | None], np.ndarray]:
        """Each plant's cover (None when not visible), and which plants are visible."""
        visible = (self.stage >= _GROW) & (self.stage <= _WILT) & (self.radius > 0)
        if self.alphagarden:  # a seed is in its cell's `nearby` set from the start: it
            visible |= self.stage == _GERM  # takes light and water there (garden.py 180)
        reach = np.maximum(self.radius, _MIN_COVER_RADIUS_CM).astype(np.float32)
        covers: list[Cover | None] = []
        for i in range(len(self.ids)):
            if not visible[i]:
                covers.append(None)
                continue
            cx, cy, r = float(self.center[i, 0]), float(self.center[i, 1]), float(reach[i])
            # every cell whose centre (j + 0.5 cm) can lie within the reach, and a margin
            rows = slice(max(0, math.floor(cy - r - 0.5)),
                         min(self.rows, math.ceil(cy + r - 0.5) + 1))
            cols = slice(max(0, math.floor(cx - r - 0.5)),
                         min(self.cols, math.ceil(cx + r - 0.5) + 1))
            covers.append(Cover(rows, cols, self.dist[i, rows, cols] <= reach[i]))
        return covers, visible

    def _light(self, covers: list[Cover | None], visible: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        n = len(self.ids)
        cells = np.array([0.0 if c is None else float(np.count_nonzero(c.mask))
                          for c in covers])
        light = np.zeros(n)
        owner = np.zeros((self.rows, self.cols), dtype=np.int32)
        vis = np.flatnonzero(visible)
        if vis.size:
            # visible plants tallest first (ties: larger radius, then the lower index); each
            # cell's k-th tallest cover gets light_weights[k]
            key = (self.height + 1e-6 * self.radius)[vis].astype(np.float32)
            weights = np.zeros(vis.size + 1)
            depth = min(3, vis.size)
            weights[:depth] = self.params.constants.light_weights[:depth]
            above = np.zeros((self.rows, self.cols), dtype=np.int32)  # taller covers so far
            for i in vis[np.argsort(-key, kind="stable")]:
                cover = covers[i]
                assert cover is not None
                box_above, box_owner, m = above[cover.rows, cover.cols], \
                    owner[cover.rows, cover.cols], cover.mask
                light[i] = weights[box_above[m]].sum()
                box_owner[m & (box_above == 0)] = i + 1
                box_above[m] += 1
        self.last_owner = owner
        return light, cells

    def _uptake(
        self, covers: list[Cover | None], visible: np.ndarray, desired: np.ndarray,
        cells: np.ndarray
    ) -> np.ndarray:
        w = self.params.water
        taken = np.zeros(len(self.ids))
        # AlphaGardenSim serves a cell's plants in random order while the cell holds more
        # than the wilting point, each the smaller of the cell's water and desired / cells,
        # and the soil gives up 1/15 of it; polyprune serves the tallest first and conserves
        # water above the wilting point
        order = (self.rng.permutation(len(self.ids)) if self.alphagarden
                 else np.argsort(-self.height, kind="stable"))
        for i in order:
            cover = covers[i]
            if not visible[i] or cover is None or cells[i] == 0 or desired[i] <= 0:
                continue
            vwc, m = self.vwc[cover.rows, cover.cols], cover.mask
            if self.alphagarden:
                here = vwc[m]
                take = np.where(here > w.wilting_point_vwc,
                                np.minimum(desired[i] / cells[i], here), 0.0)
                vwc[m] = here - take * AG_UPTAKE_SOIL_FRACTION
            else:
                available = np.clip(vwc[m] - w.wilting_point_vwc, 0, None)
                take = np.minimum(desired[i] / cells[i], available)
                vwc[m] -= take
            taken[i] = take.sum()
        return taken

    def _grow(self, light: np.ndarray, cells: np.ndarray, taken: np.ndarray) -> None:
        c = self.params.constants
        growing = (self.stage == _GROW) & (self.recovery_days == 0)
        if self.alphagarden:  # a plant appears at the end of its germination: it grows
            growing &= self.days_in_stage > 0  # from the next day (plant_stage.py 86-95)
        self.recovery_days = np.maximum(0, self.recovery_days - 1)
        lit = np.divide(light, cells, out=np.zeros_like(light), where=cells > 0)
        u = np.clip(lit, c.k1, c.k2)
        g = (self.c1 / c.k2) * taken * np.clip(1.0 - self.radius / self.r_max, 0.0, None)
        g = np.where(growing, g, 0.0)
        self.height += (1.0 - u) * g
        self.radius = np.minimum(self.radius + u * g, np.maximum(self.r_max, self.radius))
        wilting = self.stage == _WILT
        self.radius[wilting] *= self.wilt_factor[wilting]

    def _stress(self, desired: np.ndarray, taken: np.ndarray) -> None:
        w = self.params.water
        alive = (self.stage == _GROW) | (self.stage == _WAIT)
        stressed = alive & (desired > 0) & (taken < w.stress_water_fraction * desired)
        self.stress_days = np.where(stressed, self.stress_days + 1, 0)
        self.radius[stressed] *= w.stress_shrink_per_day
        for i in np.flatnonzero(stressed & (self.stress_days >= w.stress_days_to_death)):
            self._die(int(i))

    def _evaporate(self, watered: np.ndarray) -> None:
        w = self.params.water
        z = self.rng.standard_normal(watered.shape)
        (wet_mean, wet_sd), (dry_mean, dry_sd) = w.evaporation_watered_vwc, w.evaporation_dry_vwc
        loss = np.where(watered, wet_mean + wet_sd * z, dry_mean + dry_sd * z)
        self.vwc = np.clip(self.vwc - loss.clip(0), 0, w.max_vwc)

    def _update_distances(self) -> None:
        cx = self.center[:, 0].astype(np.float32)[:, None, None]
        cy = self.center[:, 1].astype(np.float32)[:, None, None]
        self.dist = np.sqrt((self._xx[None] - cx) ** 2 + (self._yy[None] - cy) ** 2)

    # ----- actions and views -----

    def prune(self, plant_id: str, *, rate: float | None = None,
              radius_cm: float | None = None, recovery_days: int = 0) -> float:
        """Cut a plant back by a prune rate (r <- r (1 - rate)) or to a measured radius (cm);
        it then does not grow for `recovery_days` days (a later cut can only lengthen that).

        Returns the new radius in cm.
        """
        if (rate is None) == (radius_cm is None):
            raise ValueError("prune needs exactly one of rate or radius_cm")
        if recovery_days < 0:
            raise ValueError(f"recovery days must be >= 0, got {recovery_days}")
        i = self._plant_index(plant_id)
        self.recovery_days[i] = max(int(self.recovery_days[i]), recovery_days)
        if rate is not None:
            if not 0.0 <= rate <= 1.0:
                raise ValueError(f"prune rate must lie in 0..1, got {rate}")
            self.radius[i] *= 1.0 - rate
        else:
            assert radius_cm is not None
            if radius_cm < 0:
                raise ValueError(f"pruned radius must be >= 0 cm, got {radius_cm}")
            self.radius[i] = min(self.radius[i], radius_cm)
        return float(self.radius[i])

    def radius_cm(self, plant_id: str) -> float:
        """A plant's radius today, cm."""
        return float(self.radius[self._plant_index(plant_id)])

    def _plant_index(self, plant_id: str) -> int:
        try:
            return self._index[plant_id]
        except KeyError:
            raise KeyError(f"no plant {plant_id!r} in this garden") from None

    def state(self) -> GardenState:
        """The garden today as a GardenState (disks at the plants' centres)."""
        return GardenState(
            day=self.day,
            placement=self.placement,
            disks={pid: Disk((float(self.center[i, 0]), float(self.center[i, 1])),
                             float(self.radius[i])) for i, pid in enumerate(self.ids)},
            stages={pid: _STAGES[self.stage[i]] for i, pid in enumerate(self.ids)},
            heights_cm={pid: float(self.height[i]) for i, pid in enumerate(self.ids)},
        )

    def label_map(self) -> np.ndarray:
        """Type label id of the tallest plant over each cell as of the last step (0 soil)."""
        lut = np.concatenate([[0], self.type_label]).astype(np.uint8)
        return lut[self.last_owner]

    def metrics(self) -> GardenMetrics:
        """Coverage and diversity of today's canopy."""
        if self.day == 0:
            return metrics_from_labels(np.zeros((self.rows, self.cols), np.uint8),
                                       self.placement.type_names)
        return metrics_from_labels(self.label_map(), self.placement.type_names)

    def refresh_canopy(self) -> None:
        """Recompute today's canopy ownership (after a prune) without growing."""
        covers, visible = self._covers()
        self._light(covers, visible)


def predict_next_day(state: GardenState, params: ParameterSet, seed: int = 0) -> GardenState:
    """The state one day after `state` with ample water: the largest radii plants can reach."""
    sim = GardenSimulator.from_state(state, params, seed, ample_water=True)
    sim.step(irrigation=[])
    return sim.state()
