"""Small garden states for the renderer tests."""

from __future__ import annotations

from edge.garden.state import Bed, Disk, GardenState, Placement, Plant, Stage, load_placement
from edge.garden.types import plant_catalog

HALF_BED = Bed(150.0, 150.0)


def make_state(
    plants: list[tuple[str, str, tuple[float, float], float, float]],
    bed: Bed = HALF_BED,
    day: int = 30,
    stages: dict[str, Stage] | None = None,
) -> GardenState:
    """A state from (id, type, centre cm, radius cm, height cm) tuples, all growing."""
    placement = Placement(bed, tuple(Plant(pid, t, c) for pid, t, c, _, _ in plants), "test")
    return GardenState(
        day=day,
        placement=placement,
        disks={pid: Disk(c, r) for pid, _, c, r, _ in plants},
        stages={pid: (stages or {}).get(pid, Stage.GROWTH) for pid, *_ in plants},
        heights_cm={pid: h for pid, _, _, _, h in plants},
    )


def dense_garden() -> GardenState:
    """The paper-20 placement, grown dense: radius 0.75 r_max (some seedlings, one wilting,
    one germinating, one dead)."""
    placement = load_placement("paper-20")
    cat = plant_catalog()
    disks, stages, heights = {}, {}, {}
    for i, p in enumerate(placement.plants):
        r = 0.75 * cat.get(p.type).r_max_cm if i % 6 else 3.0
        disks[p.id] = Disk(p.seed_cm, r)
        stages[p.id] = Stage.GROWTH
        heights[p.id] = 0.43 * r + 0.1 * i
    stages[placement.plants[4].id] = Stage.WILTING
    stages[placement.plants[7].id] = Stage.GERMINATION
    stages[placement.plants[9].id] = Stage.DEAD
    disks[placement.plants[7].id] = Disk(placement.plants[7].seed_cm, 0.0)
    disks[placement.plants[9].id] = Disk(placement.plants[9].seed_cm, 0.0)
    return GardenState(35, placement, disks, stages, heights)
