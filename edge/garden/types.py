"""Plant types and simulator parameter sets, loaded from the package's data files."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Literal

from edge.errors import UserError
from edge.garden.schema import bounded, from_doc, to_doc

DATA = resources.files("edge.garden") / "data"


@dataclass(frozen=True)
class PlantType:
    """One plant type: its paper r_max (cm, diversity normalisation) and label colour (RGB)."""

    name: str
    r_max_cm: float = bounded(gt=0)
    label_rgb: tuple[int, int, int] = bounded(each_ge=0)


@dataclass(frozen=True)
class PlantCatalog:
    """All plant types, in label order: type i has label id i + 1 (0 is background)."""

    types: tuple[PlantType, ...]
    about: str = ""
    background_rgb: tuple[int, int, int] = (0, 0, 0)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(t.name for t in self.types)

    def get(self, name: str) -> PlantType:
        for t in self.types:
            if t.name == name:
                return t
        raise UserError(f"unknown plant type {name!r} (known: {', '.join(self.names)})")

    def label_id(self, name: str) -> int:
        """Label id of a type in label maps: 1..n; 0 is background."""
        return self.names.index(self.get(name).name) + 1


MeanSd = tuple[float, float]


@dataclass(frozen=True)
class TypeGrowth:
    """Growth parameters of one type as (mean, sd): radius in cm, times in days, c1 per vwc-cell."""

    max_radius_cm: MeanSd = bounded(each_ge=0)
    germination_days: MeanSd = bounded(each_ge=0)
    maturation_days: MeanSd = bounded(each_ge=0)
    c1: MeanSd = bounded(each_ge=0)


@dataclass(frozen=True)
class GrowthConstants:
    """Constants of the first-order growth model shared by all types: c2 is the desired
    water in vwc-cells per sqrt(light unit)."""

    c2: float = bounded(gt=0)
    k1: float = bounded(gt=0, lt=1)
    k2: float = bounded(gt=0, lt=1)
    h0_cm: float = bounded(ge=0)
    r0_cm: float = bounded(gt=0)
    waiting_days: MeanSd = bounded(each_ge=0)
    wilting_days: MeanSd = bounded(each_ge=0)
    wilt_final_radius_cm: float = bounded(gt=0)
    light_weights: tuple[float, float, float] = bounded(each_ge=0)


@dataclass(frozen=True)
class WaterModel:
    """Soil water: volumetric water content (vwc, 0..1) per 1 cm cell over a soil depth;
    `lateral_spread_cm` is the sd of the sideways spread of a dose."""

    soil_depth_cm: float = bounded(gt=0)
    initial_vwc: MeanSd = bounded(each_ge=0)
    max_vwc: float = bounded(gt=0, le=1)
    wilting_point_vwc: float = bounded(ge=0)
    irrigation_outer_radius_cm: float = bounded(gt=0)
    irrigation_inner_radius_cm: float = bounded(ge=0)
    lateral_spread_cm: float = bounded(ge=0)
    evaporation_watered_vwc: MeanSd = bounded(each_ge=0)
    evaporation_dry_vwc: MeanSd = bounded(each_ge=0)
    stress_water_fraction: float = bounded(ge=0, le=1)
    stress_shrink_per_day: float = bounded(gt=0, le=1)
    stress_days_to_death: int = bounded(ge=1)


@dataclass(frozen=True)
class ParameterSet:
    """A named, selectable set of simulator parameters with its provenance.

    `mechanics` "alphagarden" runs AlphaGardenSim's own water uptake, irrigation, per-type
    radius draws, stage days and analytic policy (the AG_ constants and branches of
    edge.garden.sim, edge.garden.policy.AlphaGardenAnalyticPolicy). `prune_protocol` names
    the days the set's protocol prunes on by default: the seed paper's (day 30, every 5
    days) or AlphaGardenSim's (every day from day 21).
    """

    name: str
    provenance: str
    constants: GrowthConstants
    water: WaterModel
    types: dict[str, TypeGrowth]
    fit: dict[str, object] | None = None
    mechanics: Literal["polyprune", "alphagarden"] = "polyprune"
    prune_protocol: Literal["paper", "alphagarden"] = "paper"

    def growth(self, type_name: str) -> TypeGrowth:
        try:
            return self.types[type_name]
        except KeyError:
            raise UserError(
                f"parameter set {self.name!r} has no growth parameters for type {type_name!r}"
            ) from None

    def replace(self, **changes: object) -> ParameterSet:
        """A copy with some top-level fields changed."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]


@cache
def plant_catalog() -> PlantCatalog:
    """The packaged plant types."""
    return from_doc(PlantCatalog, json.loads((DATA / "plant_types.json").read_text()),
                    "plant_types.json")


PARAMETER_SETS = ("research", "calibrated")


def load_parameter_set(name_or_path: str) -> ParameterSet:
    """A packaged parameter set by name (`research`, `calibrated`) or a JSON file by path."""
    if name_or_path in PARAMETER_SETS:
        text = (DATA / f"params_{name_or_path}.json").read_text()
        where = f"parameter set {name_or_path!r}"
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise UserError(
                f"unknown parameter set {name_or_path!r}: use one of {', '.join(PARAMETER_SETS)}"
                " or the path of a parameter-set JSON file"
            )
        text = path.read_text()
        where = str(path)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UserError(f"{where}: not valid JSON: {exc}") from None
    params = parameter_set_from_doc(doc, where)
    missing = set(plant_catalog().names) - set(params.types)
    if missing:
        raise UserError(f"{where}: no growth parameters for {', '.join(sorted(missing))}")
    return params


def parameter_set_from_doc(doc: object, where: str = "parameter set") -> ParameterSet:
    """A parameter set from its JSON document; UserError names the first wrong field."""
    return from_doc(ParameterSet, doc, where)


def parameter_set_doc(params: ParameterSet) -> dict[str, object]:
    """The parameter set as a JSON-ready document."""
    return to_doc(params, exclude_none=True)


def parameter_set_json(params: ParameterSet) -> str:
    """The parameter set as the JSON text of a data file."""
    return json.dumps(parameter_set_doc(params), indent=2) + "\n"
