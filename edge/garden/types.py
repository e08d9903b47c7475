"""Plant types and simulator parameter sets, loaded from the package's data files."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from edge.errors import UserError

DATA = resources.files("edge.garden") / "data"


class PlantType(BaseModel):
    """One plant type: its paper r_max (cm, diversity normalisation) and label colour (RGB)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str
    r_max_cm: float = Field(gt=0)
    label_rgb: tuple[int, int, int]


class PlantCatalog(BaseModel):
    """All plant types, in label order: type i has label id i + 1 (0 is background)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    about: str = ""
    types: tuple[PlantType, ...]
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


class TypeGrowth(BaseModel):
    """Growth parameters of one type as (mean, sd): radius in cm, times in days, c1 per vwc-cell."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    max_radius_cm: MeanSd
    germination_days: MeanSd
    maturation_days: MeanSd
    c1: MeanSd

    @field_validator("max_radius_cm", "germination_days", "maturation_days", "c1")
    @classmethod
    def _non_negative(cls, v: MeanSd) -> MeanSd:
        if v[0] < 0 or v[1] < 0:
            raise ValueError("mean and sd must be >= 0")
        return v


class GrowthConstants(BaseModel):
    """Constants of the first-order growth model shared by all types."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    c2: float = Field(gt=0, description="desired water, vwc-cells per sqrt(light unit)")
    k1: float = Field(gt=0, lt=1)
    k2: float = Field(gt=0, lt=1)
    h0_cm: float = Field(ge=0)
    r0_cm: float = Field(gt=0)
    waiting_days: MeanSd
    wilting_days: MeanSd
    wilt_final_radius_cm: float = Field(gt=0)
    light_weights: tuple[float, float, float]


class WaterModel(BaseModel):
    """Soil water: volumetric water content (vwc, 0..1) per 1 cm cell over a soil depth."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    soil_depth_cm: float = Field(gt=0)
    initial_vwc: MeanSd
    max_vwc: float = Field(gt=0, le=1)
    wilting_point_vwc: float = Field(ge=0)
    irrigation_outer_radius_cm: float = Field(gt=0)
    irrigation_inner_radius_cm: float = Field(ge=0)
    lateral_spread_cm: float = Field(ge=0, description="sd of the sideways spread of a dose")
    evaporation_watered_vwc: MeanSd
    evaporation_dry_vwc: MeanSd
    stress_water_fraction: float = Field(ge=0, le=1)
    stress_shrink_per_day: float = Field(gt=0, le=1)
    stress_days_to_death: int = Field(ge=1)


class ParameterSet(BaseModel):
    """A named, selectable set of simulator parameters with its provenance."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str
    provenance: str
    constants: GrowthConstants
    water: WaterModel
    types: dict[str, TypeGrowth]
    fit: dict[str, object] | None = None
    mechanics: Literal["polyprune", "alphagarden"] = Field(
        "polyprune", description="alphagarden: AlphaGardenSim's own water uptake, irrigation, "
        "per-type radius draws, stage days and analytic policy (the AG_ constants and "
        "branches of edge.garden.sim, edge.garden.policy.AlphaGardenAnalyticPolicy)")
    prune_protocol: Literal["paper", "alphagarden"] = Field(
        "paper", description="the days the set's protocol prunes on by default: the seed "
        "paper's (day 30, every 5 days) or AlphaGardenSim's (every day from day 21)")

    def growth(self, type_name: str) -> TypeGrowth:
        try:
            return self.types[type_name]
        except KeyError:
            raise UserError(
                f"parameter set {self.name!r} has no growth parameters for type {type_name!r}"
            ) from None


@cache
def plant_catalog() -> PlantCatalog:
    """The packaged plant types."""
    return PlantCatalog.model_validate_json((DATA / "plant_types.json").read_text())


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
        params = ParameterSet.model_validate_json(text)
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(p) for p in first["loc"])
        raise UserError(f"{where}: {loc}: {first['msg']}") from None
    missing = set(plant_catalog().names) - set(params.types)
    if missing:
        raise UserError(f"{where}: no growth parameters for {', '.join(sorted(missing))}")
    return params


def parameter_set_json(params: ParameterSet) -> str:
    """The parameter set as the JSON text of a data file."""
    return json.dumps(params.model_dump(mode="json", exclude_none=True), indent=2) + "\n"
