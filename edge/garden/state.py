"""Plants, their disks and the state of a garden on a day, in cm; seed placements as JSON."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from types import MappingProxyType

from edge.errors import UserError
from edge.garden.types import plant_catalog

MIN_SEED_SPACING_CM = 1.0


class Stage(StrEnum):
    """Life stage of a plant (AlphaGardenSim's stages)."""

    GERMINATION = "germination"
    GROWTH = "growth"
    WAITING = "waiting"
    WILTING = "wilting"
    DEAD = "dead"

    @property
    def visible(self) -> bool:
        """Whether the plant has a canopy above the soil."""
        return self in (Stage.GROWTH, Stage.WAITING, Stage.WILTING)


@dataclass(frozen=True)
class Disk:
    """A plant's bounding disk: centre (x, y) and radius, in cm from the bed's origin corner."""

    center_cm: tuple[float, float]
    radius_cm: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.radius_cm) and self.radius_cm >= 0):
            raise ValueError(f"disk radius must be a finite number >= 0 cm, got {self.radius_cm}")

    @property
    def area_cm2(self) -> float:
        return math.pi * self.radius_cm**2

    def contains(self, x_cm: float, y_cm: float) -> bool:
        return math.hypot(x_cm - self.center_cm[0], y_cm - self.center_cm[1]) <= self.radius_cm


@dataclass(frozen=True)
class Plant:
    """A planted seed: its id, type name and seed position (cm)."""

    id: str
    type: str
    seed_cm: tuple[float, float]


@dataclass(frozen=True)
class Bed:
    """A garden bed (one half of the FarmBot bed), width along x and depth along y, in cm."""

    width_cm: float = 150.0
    height_cm: float = 150.0

    @property
    def area_cm2(self) -> float:
        return self.width_cm * self.height_cm

    def contains(self, x_cm: float, y_cm: float) -> bool:
        return 0.0 <= x_cm <= self.width_cm and 0.0 <= y_cm <= self.height_cm


@dataclass(frozen=True)
class Placement:
    """A seed placement: the bed and its plants."""

    bed: Bed
    plants: tuple[Plant, ...]
    name: str = ""

    @property
    def type_names(self) -> tuple[str, ...]:
        """The types present, in catalog order."""
        present = {p.type for p in self.plants}
        return tuple(n for n in plant_catalog().names if n in present)

    def plant(self, plant_id: str) -> Plant:
        for p in self.plants:
            if p.id == plant_id:
                return p
        raise UserError(f"no plant {plant_id!r} in placement {self.name or '(unnamed)'}")

    def to_json(self) -> str:
        doc = {
            "name": self.name,
            "bed": {"width_cm": self.bed.width_cm, "height_cm": self.bed.height_cm},
            "plants": [
                {"id": p.id, "type": p.type, "x_cm": p.seed_cm[0], "y_cm": p.seed_cm[1]}
                for p in self.plants
            ],
        }
        return json.dumps(doc, indent=2) + "\n"


def validate_placement(placement: Placement, where: str = "placement") -> Placement:
    """Check types, bounds and spacing; raise UserError naming the first problem."""
    catalog = plant_catalog()
    if not placement.plants:
        raise UserError(f"{where}: no plants")
    seen: dict[str, Plant] = {}
    for p in placement.plants:
        if p.id in seen:
            raise UserError(f"{where}: plant id {p.id!r} used twice")
        if p.type not in catalog.names:
            raise UserError(
                f"{where}: plant {p.id!r} has unknown type {p.type!r}"
                f" (known: {', '.join(catalog.names)})"
            )
        x, y = p.seed_cm
        if not (math.isfinite(x) and math.isfinite(y)) or not placement.bed.contains(x, y):
            raise UserError(
                f"{where}: plant {p.id!r} seed at ({x}, {y}) cm is outside the"
                f" {placement.bed.width_cm:g} x {placement.bed.height_cm:g} cm bed"
            )
        for q in seen.values():
            if math.dist(p.seed_cm, q.seed_cm) < MIN_SEED_SPACING_CM:
                raise UserError(
                    f"{where}: plants {q.id!r} and {p.id!r} are on one spot"
                    f" (seeds less than {MIN_SEED_SPACING_CM:g} cm apart)"
                )
        seen[p.id] = p
    return placement


def placement_from_dict(doc: object, where: str = "placement") -> Placement:
    """A validated placement from its JSON document."""
    try:
        assert isinstance(doc, dict), "the document must be a JSON object"
        bed_doc = doc.get("bed", {})
        assert isinstance(bed_doc, dict), "'bed' must be an object"
        bed = Bed(float(bed_doc.get("width_cm", 150.0)), float(bed_doc.get("height_cm", 150.0)))
        assert bed.width_cm > 0 and bed.height_cm > 0, "bed sizes must be > 0 cm"
        plants_doc = doc["plants"]
        assert isinstance(plants_doc, list), "'plants' must be a list"
        plants = []
        for i, p in enumerate(plants_doc):
            assert isinstance(p, dict), f"plants[{i}] must be an object"
            for key in ("type", "x_cm", "y_cm"):
                assert key in p, f"plants[{i}] has no {key!r}"
            plants.append(
                Plant(str(p.get("id", f"{p['type']}_{i}")), str(p["type"]),
                      (float(p["x_cm"]), float(p["y_cm"])))
            )
    except KeyError as exc:
        raise UserError(f"{where}: missing key {exc.args[0]!r}") from None
    except (AssertionError, TypeError, ValueError) as exc:
        raise UserError(f"{where}: {exc}") from None
    return validate_placement(Placement(bed, tuple(plants), str(doc.get("name", ""))), where)


PLACEMENTS = ("paper-20", "paper-16")


def load_placement(name_or_path: str | Path) -> Placement:
    """A packaged placement by name (`paper-20`, `paper-16`) or a JSON file by path."""
    from edge.garden.types import DATA

    if str(name_or_path) in PLACEMENTS:
        text = (DATA / f"placement_{name_or_path}.json").read_text()
        where = f"placement {name_or_path}"
    else:
        path = Path(name_or_path)
        where = str(path)
        try:
            text = path.read_text()
        except OSError as exc:
            raise UserError(f"cannot read placement file {path}: {exc.strerror}") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UserError(f"{where}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    return placement_from_dict(doc, where)


def save_placement(placement: Placement, path: str | Path) -> None:
    Path(path).write_text(placement.to_json())


@dataclass(frozen=True)
class GardenState:
    """The garden on a day: each plant's disk and stage; heights (cm) when known."""

    day: int
    placement: Placement
    disks: Mapping[str, Disk]
    stages: Mapping[str, Stage]
    heights_cm: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        ids = {p.id for p in self.placement.plants}
        if set(self.disks) != ids or set(self.stages) != ids:
            raise ValueError("a GardenState needs a disk and a stage for every plant")
        object.__setattr__(self, "disks", MappingProxyType(dict(self.disks)))
        object.__setattr__(self, "stages", MappingProxyType(dict(self.stages)))
        object.__setattr__(self, "heights_cm", MappingProxyType(dict(self.heights_cm)))

    @property
    def plants(self) -> tuple[Plant, ...]:
        return self.placement.plants

    @classmethod
    def initial(cls, placement: Placement) -> GardenState:
        """Day 0: every plant a seed of radius 0 at its seed position."""
        return cls(
            day=0,
            placement=placement,
            disks={p.id: Disk(p.seed_cm, 0.0) for p in placement.plants},
            stages={p.id: Stage.GERMINATION for p in placement.plants},
        )

    def height_cm(self, plant_id: str) -> float:
        """Known height, else an estimate from the radius (taller plants are wider)."""
        h = self.heights_cm.get(plant_id)
        return float(h) if h is not None else 0.43 * self.disks[plant_id].radius_cm

    def canopy_height_cm(self, point_cm: tuple[float, float]) -> float:
        """Height of the tallest visible plant whose disk covers `point_cm` (0: soil), cm."""
        return max((self.height_cm(pid) for pid, d in self.disks.items()
                    if self.stages[pid].visible and d.radius_cm > 0
                    and d.contains(*point_cm)), default=0.0)

    def with_disks(self, disks: Mapping[str, Disk], day: int | None = None) -> GardenState:
        return GardenState(
            self.day if day is None else day, self.placement, {**self.disks, **disks},
            self.stages, self.heights_cm,
        )

    def to_dict(self) -> dict[str, object]:
        return {
            "day": self.day,
            "placement": json.loads(self.placement.to_json()),
            "plants": {
                pid: {
                    "x_cm": round(d.center_cm[0], 3),
                    "y_cm": round(d.center_cm[1], 3),
                    "radius_cm": round(d.radius_cm, 3),
                    "stage": self.stages[pid].value,
                    **({"height_cm": round(self.heights_cm[pid], 3)}
                       if pid in self.heights_cm else {}),
                }
                for pid, d in self.disks.items()
            },
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, object], where: str = "garden state") -> GardenState:
        try:
            placement = placement_from_dict(doc["placement"], where + ": placement")
            plants = doc["plants"]
            assert isinstance(plants, Mapping), "'plants' must be an object"
            disks, stages, heights = {}, {}, {}
            for pid, p in plants.items():
                disks[pid] = Disk((float(p["x_cm"]), float(p["y_cm"])), float(p["radius_cm"]))
                stages[pid] = Stage(p["stage"])
                if "height_cm" in p:
                    heights[pid] = float(p["height_cm"])
            return cls(int(doc["day"]), placement, disks, stages, heights)  # type: ignore[arg-type]
        except KeyError as exc:
            raise UserError(f"{where}: missing key {exc.args[0]!r}") from None
        except (AssertionError, TypeError, ValueError) as exc:
            raise UserError(f"{where}: {exc}") from None
