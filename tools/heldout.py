"""The held-out gardens of every perception figure, and the guard that keeps them out of
training.

Ten gardens of the protocol (two plants of each of the ten types on 1.5 x 1.5 m, placed at
random), each with its own simulator and appearance seed. Their placements come from a
random stream of their own (a seed sequence no training tool's integer seed can give), and
their garden seeds lie in a reserved range that the training tools refuse: a figure
measured on them is measured on gardens that no training run used.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from drivers.sim.appearance import TWIN_LOOKS_SEEDS
from edge.garden.placement import random_placement
from edge.garden.state import Placement
from edge.garden.types import plant_catalog

HELD_OUT_SEEDS: tuple[int, ...] = tuple(range(7_700_001, 7_700_011))
"""The garden (simulator and appearance) seeds of the held-out gardens."""
_PLACEMENT_STREAM = 0x4E1D_0077
"""First word of the held-out placements' seed sequence (never an integer seed's)."""


@dataclass(frozen=True)
class HeldOutGarden:
    """One held-out garden: its seed (simulator, appearance, lighting) and placement."""

    seed: int
    placement: Placement

    @property
    def name(self) -> str:
        return self.placement.name


def held_out_gardens(count: int | None = None) -> list[HeldOutGarden]:
    """The first `count` held-out gardens (all ten by default), always the same."""
    if count is not None and not 1 <= count <= len(HELD_OUT_SEEDS):
        raise ValueError(f"there are {len(HELD_OUT_SEEDS)} held-out gardens, asked for {count}")
    seeds = HELD_OUT_SEEDS[:count]
    names = plant_catalog().names
    return [HeldOutGarden(s, random_placement(names, np.random.default_rng([_PLACEMENT_STREAM, s]),
                                              name=f"held-out-{s}"))
            for s in seeds]


class HeldOutSeedError(ValueError):
    """A training run would render a held-out garden."""


def is_reserved(seed: int) -> bool:
    """Whether no training tool may render with `seed`: a held-out garden's, or the looks of
    the twin service's gardens (the demo's)."""
    return seed in HELD_OUT_SEEDS or seed in TWIN_LOOKS_SEEDS


def refuse_held_out(tool: str, garden_seeds: Iterable[int]) -> list[int]:
    """The training garden seeds, sorted; HeldOutSeedError naming the clash when any of
    them is a held-out garden's or the looks of the twin service's gardens (the demo's)."""
    seeds = sorted({int(s) for s in garden_seeds})
    clash = sorted(set(seeds) & set(HELD_OUT_SEEDS))
    if clash:
        raise HeldOutSeedError(
            f"{tool}: garden seeds {clash} are held-out gardens (tools/heldout.py,"
            f" {HELD_OUT_SEEDS[0]}-{HELD_OUT_SEEDS[-1]}); choose another --seed")
    twin = [s for s in seeds if s in TWIN_LOOKS_SEEDS]
    if twin:
        raise HeldOutSeedError(
            f"{tool}: garden seeds {twin[:5]}{' ...' if len(twin) > 5 else ''} are the looks"
            f" of the twin service's and the demo's gardens ({TWIN_LOOKS_SEEDS.start}-"
            f"{TWIN_LOOKS_SEEDS.stop - 1}, drivers/sim/appearance.py); choose another --seed")
    return seeds
