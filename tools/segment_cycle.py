#!/usr/bin/env python3
"""Segment every day of a rendered cycle with the ONNX model; write the label maps.

Grows a placement on the simulator, renders each day's overhead image with the twin
camera at 11.6 px/cm, segments it as on the Pi (optionally with the location prior from
the previous day's true disks) and writes DIR/day_NNN.png in the label colours, at the
model's scale. `tools/eval_tracking.py --labels DIR` then tracks those maps against the
true disks of the same run.

The garden is the twin service's of cycle `--seed`: its growth seeded by the cycle, its
looks by the twin's reserved seed for it (drivers/sim/appearance.py), which no model was
trained on.

    python tools/segment_cycle.py --out out/model_labels [--prior] [--seed 1]
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from drivers.sim import PX_PER_CM, GardenAppearance, render_overhead, twin_looks_seed
from edge.garden.sim import GardenSimulator
from edge.garden.state import GardenState, Placement, load_placement
from edge.garden.types import ParameterSet, load_parameter_set
from edge.perception.cli import colour_mask
from edge.perception.prior import LocationPrior
from edge.perception.segmentation import DEFAULT_MODEL, SegmentationModel


def segmented_days(placement: Placement, params: ParameterSet, days: int, seed: int,
                   model: SegmentationModel, *, prior: bool = True,
                   looks_seed: int | None = None) -> Iterator[tuple[GardenState, np.ndarray]]:
    """Each day 1..`days` of the garden (simulator and, unless `looks_seed` is given, looks
    seeded by `seed`): its true state and the model's label map (model scale) of the twin
    camera's image at PX_PER_CM, segmented as on the Pi, with the location prior of the
    previous day's true disks when `prior`."""
    sim = GardenSimulator(placement, params, seed)
    appearance = GardenAppearance(seed if looks_seed is None else looks_seed)
    for _ in range(days):
        previous = sim.state()
        sim.step()
        state = sim.state()
        frame = render_overhead(state, appearance, px_per_cm=PX_PER_CM)
        seg = model.segment(frame.image_bgr, PX_PER_CM,
                            LocationPrior.from_state(previous, params) if prior else None)
        yield state, seg.labels


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    ap.add_argument("--placement", default="paper-20")
    ap.add_argument("--params", default="calibrated")
    ap.add_argument("--days", type=int, default=60)
    ap.add_argument("--seed", type=int, default=1, help="the twin garden's cycle (1..10000)")
    ap.add_argument("--prior", action="store_true", help="use the location prior")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    try:
        looks_seed = twin_looks_seed(args.seed)
    except ValueError as e:
        ap.error(str(e))
    args.out.mkdir(parents=True, exist_ok=True)
    model = SegmentationModel.load(args.model)
    for state, labels in segmented_days(load_placement(args.placement),
                                        load_parameter_set(args.params), args.days, args.seed,
                                        model, prior=args.prior,
                                        looks_seed=looks_seed):
        cv2.imwrite(str(args.out / f"day_{state.day:03d}.png"), colour_mask(labels))
        print(f"\rday {state.day}/{args.days}", end="", flush=True)
    print(f"\nwrote {args.days} label maps to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
