"""What the overhead camera measures of a garden: coverage and diversity of the twin's exact
label map (each pixel owned by the tallest visible leaf, gaps between leaves bare), the way
the seed paper measured Table II from its images, rather than of the simulator's disks."""

from __future__ import annotations

import numpy as np

from drivers.sim.appearance import GardenAppearance
from drivers.sim.render import render_overhead
from drivers.sim.textures import DayLighting
from edge.garden.metrics import GardenMetrics, metrics_from_labels
from edge.garden.policy import canopy_shares
from edge.garden.state import GardenState

CALIBRATION_PX_PER_CM = 5.8
"""The label map's scale (px/cm): the demo camera's (coverage reads about 0.013 higher at
2 px/cm, diversity the same within 0.002)."""


def _labels(state: GardenState, seed: int, px_per_cm: float) -> np.ndarray:
    frame = render_overhead(state, GardenAppearance(seed=seed), px_per_cm=px_per_cm,
                            lighting=DayLighting.neutral(state.day))
    return frame.labels


def label_map_metrics(state: GardenState, seed: int,
                      px_per_cm: float = CALIBRATION_PX_PER_CM) -> GardenMetrics:
    """Metrics of the label map the twin renders of `state` with looks seeded by `seed` (the
    `GardenWorld`'s seed), over the placement's types. Leaves cut by the twin's tools are
    not known here: a pruned plant shows as its smaller disk's leaves."""
    return metrics_from_labels(_labels(state, seed, px_per_cm), state.placement.type_names)


def label_map_shares(state: GardenState, seed: int,
                     px_per_cm: float = CALIBRATION_PX_PER_CM) -> dict[str, float] | None:
    """Each type's share of the canopy in the same label map: what the service's policy
    judges over-representation on; None without a canopy, when the policy judges on the
    disks (both as `edge.app.planner.image_shares`)."""
    return canopy_shares(_labels(state, seed, px_per_cm), state.placement.type_names) or None
