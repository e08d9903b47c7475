"""Random seed placements of the paper's protocol (k plants of each type on a bed half)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from edge.garden.state import Bed, Placement, Plant, validate_placement


def random_placement(
    type_names: Sequence[str],
    rng: np.random.Generator,
    *,
    per_type: int = 2,
    bed: Bed | None = None,
    min_spacing_cm: float = 22.0,
    margin_cm: float = 10.0,
    name: str = "random",
) -> Placement:
    """Plants of each type placed uniformly at random, at least `min_spacing_cm` apart.

    The spacing is relaxed by 10 % after every 2000 rejected draws, so it always finishes.
    """
    bed = bed or Bed()
    wanted = [t for t in type_names for _ in range(per_type)]
    order = rng.permutation(len(wanted))
    points: list[tuple[float, float]] = []
    spacing, rejected = min_spacing_cm, 0
    while len(points) < len(wanted):
        p = (float(rng.uniform(margin_cm, bed.width_cm - margin_cm)),
             float(rng.uniform(margin_cm, bed.height_cm - margin_cm)))
        if all(np.hypot(p[0] - q[0], p[1] - q[1]) >= spacing for q in points):
            points.append(p)
        else:
            rejected += 1
            if rejected % 2000 == 0:
                spacing *= 0.9
    counts: dict[str, int] = {}
    plants = []
    for k, i in enumerate(order):
        t = wanted[i]
        counts[t] = counts.get(t, 0) + 1
        x, y = points[k]
        plants.append(Plant(f"{t}_{counts[t]}", t, (round(x, 1), round(y, 1))))
    return validate_placement(Placement(bed, tuple(plants), name), name)


def research_placement(type_names: Sequence[str], rng: np.random.Generator, *,
                       plants: int = 20, bed: Bed | None = None,
                       name: str = "research") -> Placement:
    """AlphaGardenSim's own placement rule: each plant's type drawn uniformly with
    replacement, its seed on a distinct 1 cm cell anywhere on the bed (a cell's centre),
    so a garden may lack some types and hold several of others."""
    bed = bed or Bed()
    cols, rows = round(bed.width_cm), round(bed.height_cm)
    cells = rng.choice(cols * rows, size=plants, replace=False)
    kinds = rng.integers(0, len(type_names), size=plants)
    counts: dict[str, int] = {}
    placed = []
    for cell, kind in zip(cells, kinds, strict=True):
        t = type_names[int(kind)]
        counts[t] = counts.get(t, 0) + 1
        placed.append(Plant(f"{t}_{counts[t]}", t, (int(cell) % cols + 0.5,
                                                    int(cell) // cols + 0.5)))
    return validate_placement(Placement(bed, tuple(placed), name), name)
