"""The digital twin's garden for the cameras: plant looks, overhead and on-board rendering.

    appearance = GardenAppearance(seed=0)
    frame = render_overhead(state, appearance)           # image + labels, instances, disks, leaves
    view = render_onboard_view(state, appearance, OnboardCamera(height_cm=70), 40, 60,
                               conditions=CaptureConditions.draw(0, state.day),
                               soil_px_per_cm=PX_PER_CM)   # from its own pose and light
    warp = render_onboard(frame, OnboardCamera(height_cm=70), x_cm=40, y_cm=60)  # geometry
    appearance.cut(state, "kale_1", point_cm=(20, 15), radius_cm=2)   # later renders omit it
"""

from drivers.sim.appearance import (
    TWIN_LOOKS_SEEDS,
    YOUNG_RADIUS_CM,
    CutRecord,
    DrawnLeaf,
    GardenAppearance,
    Leaf,
    PlantAppearance,
    twin_looks_seed,
)
from drivers.sim.camera import OnboardCamera, OnboardFrame, render_onboard
from drivers.sim.onboard import CaptureConditions, render_onboard_view
from drivers.sim.render import (
    PAPER_FULL_BED_PX,
    PX_PER_CM,
    LeafTruth,
    OverheadFrame,
    combine_halves,
    label_palette_rgb,
    labels_to_rgb,
    render_overhead,
    rgb_to_labels,
)
from drivers.sim.styles import LeafStyle, leaf_style
from drivers.sim.textures import DayLighting

__all__ = [
    "PAPER_FULL_BED_PX",
    "PX_PER_CM",
    "TWIN_LOOKS_SEEDS",
    "YOUNG_RADIUS_CM",
    "CaptureConditions",
    "CutRecord",
    "DayLighting",
    "DrawnLeaf",
    "GardenAppearance",
    "Leaf",
    "LeafStyle",
    "LeafTruth",
    "OnboardCamera",
    "OnboardFrame",
    "OverheadFrame",
    "PlantAppearance",
    "combine_halves",
    "label_palette_rgb",
    "labels_to_rgb",
    "leaf_style",
    "render_onboard",
    "render_onboard_view",
    "render_overhead",
    "rgb_to_labels",
    "twin_looks_seed",
]
