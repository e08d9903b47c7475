"""The trackers on the twin camera's rendered label maps (leaves, gaps, occlusion)."""

import math

import numpy as np
import pytest

from drivers.sim import GardenAppearance, render_overhead
from edge.garden.sim import GardenSimulator
from edge.tracking import LabelFrame, circle_iou, make_tracker, score_day


@pytest.fixture(scope="module")
def rendered(paper20, params):
    """20 simulated days rendered at 1.5 px/cm: (label frames, true disks) per day."""
    sim = GardenSimulator(paper20, params, seed=1)
    appearance = GardenAppearance(1)
    frames, truth = [], []
    for _ in range(20):
        sim.step()
        state = sim.state()
        f = render_overhead(state, appearance, px_per_cm=1.5)
        frames.append(LabelFrame(f.labels, f.px_per_cm_x, f.px_per_cm_y, state.day))
        truth.append(dict(state.disks))
    return frames, truth


@pytest.mark.parametrize("name", ["bfs", "kmeans", "mixed"])
def test_rendered_days_are_tracked(name, rendered, paper20, params):
    frames, truth = rendered
    tracker = make_tracker(name, paper20, params)
    ious = []
    for frame, true in zip(frames, truth, strict=True):
        tracked = tracker.update(frame)
        scores = score_day(frame, tracked.garden, true)
        for s in scores.values():
            for v in (s.acu, s.ppi, s.iou):
                assert math.isnan(v) or 0.0 <= v <= 1.0
        if frame.day >= 15:
            ious += [circle_iou(tracked.garden.disks[p], true[p]) for p in true
                     if true[p].radius_cm > 3.0]
    assert np.nanmean(ious) > 0.6
    assert len(tracked.garden.disks) == len(paper20.plants)
