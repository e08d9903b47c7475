"""The tracker's output: the GardenState the policy consumes, plus, per plant, which tracker
produced its disk and a confidence (0..1)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from edge.garden.state import GardenState


@dataclass(frozen=True)
class TrackedState:
    """A tracked garden day: `garden` (disks in cm, stages), per plant `tracker` (the name of
    the tracker whose measurement made the disk, or "prior" / "wilting" when none did) and
    `confidence` (0..1: how well the label map supports the disk)."""

    garden: GardenState
    tracker: Mapping[str, str]
    confidence: Mapping[str, float]

    def __post_init__(self) -> None:
        ids = {p.id for p in self.garden.plants}
        if set(self.tracker) != ids or set(self.confidence) != ids:
            raise ValueError("a TrackedState needs a tracker name and a confidence per plant")
        for pid, c in self.confidence.items():
            if not 0.0 <= c <= 1.0:
                raise ValueError(f"confidence of {pid!r} must lie in 0..1, got {c}")
        object.__setattr__(self, "tracker", MappingProxyType(dict(self.tracker)))
        object.__setattr__(self, "confidence", MappingProxyType(dict(self.confidence)))

    @property
    def day(self) -> int:
        return self.garden.day

    def to_dict(self) -> dict[str, object]:
        """The GardenState's JSON document with `tracker` and `confidence` added per plant."""
        doc = self.garden.to_dict()
        plants = doc["plants"]
        assert isinstance(plants, dict)
        for pid, p in plants.items():
            p["tracker"] = self.tracker[pid]
            p["confidence"] = round(float(self.confidence[pid]), 4)
        return doc

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)
