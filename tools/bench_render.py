#!/usr/bin/env python3
"""Benchmark the twin camera: seconds per overhead image (full bed and half bed) and per view.

Grows the paper-20 placement with the growth simulator to a day (research parameters give
small plants, so the timed garden has its radii scaled up to a dense, late-cycle canopy), then
renders:
  - the full bed (two halves side by side) at the paper's crop, 3478 x 1630 px;
  - one half bed at 11.6 px/cm (1740 x 1740 px);
  - an on-board view (640 x 480 px) from 70 cm;
and prints the median seconds over the repeats (the first call, which makes the soil
texture for the image size, is timed apart). `--cycle-days N` also times a whole cycle: the
simulator stepped N days with a half-bed image rendered each day. `--save-example DIR` writes
DIR/render_example.png (full bed: left half as simulated, right half dense) and
DIR/render_labels.png (its label map in the paper's colours).

    python tools/bench_render.py [--day 40] [--repeats 3] [--cycle-days 60] [--save-example /tmp]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import cv2

from drivers.sim import (
    PAPER_FULL_BED_PX,
    PX_PER_CM,
    GardenAppearance,
    OnboardCamera,
    combine_halves,
    render_onboard,
    render_overhead,
)
from edge.garden.sim import GardenSimulator
from edge.garden.state import Disk, GardenState, load_placement
from edge.garden.types import load_parameter_set, plant_catalog


def dense(state: GardenState, factor: float, cap: float = 0.8) -> GardenState:
    """The state with radii and heights scaled by `factor`, radii capped at cap * r_max."""
    cat = plant_catalog()
    disks = {}
    for p in state.plants:
        d = state.disks[p.id]
        disks[p.id] = Disk(d.center_cm, min(d.radius_cm * factor, cap * cat.get(p.type).r_max_cm))
    heights = {p.id: state.height_cm(p.id) * factor for p in state.plants}
    return GardenState(state.day, state.placement, disks, state.stages, heights)


def timed(fn, repeats: int) -> tuple[float, float, object]:
    """(first call s, median of the next `repeats` calls s, last result)."""
    t0 = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return first, statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--params", default="research")
    ap.add_argument("--placement", default="paper-20")
    ap.add_argument("--day", type=int, default=40)
    ap.add_argument("--scale", type=float, default=6.0, help="radius factor of the dense garden")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cycle-days", type=int, default=60)
    ap.add_argument("--save-example", type=Path, default=None, metavar="DIR")
    args = ap.parse_args()
    placement = load_placement(args.placement)
    params = load_parameter_set(args.params)
    sim = GardenSimulator(placement, params, seed=args.seed)
    sim.run(args.day)
    grown = sim.state()
    thick = dense(grown, args.scale)
    print(f"placement {args.placement} ({len(placement.plants)} plants), params {params.name},"
          f" day {args.day}, radii x{args.scale:g} (capped at 0.8 r_max), {args.repeats} repeats")

    full = combine_halves(thick, thick)
    app = GardenAppearance(args.seed)
    first, med, frame = timed(lambda: render_overhead(full, app, size_px=PAPER_FULL_BED_PX),
                              args.repeats)
    h, w = frame.image_bgr.shape[:2]
    n_leaves = sum(len(v) for v in frame.leaves.values())
    print(f"full bed  {w} x {h} px, {len(full.plants)} plants, {n_leaves} leaves:"
          f" {med:.3f} s per image (first call, with soil texture: {first:.2f} s)")
    first, med, half = timed(lambda: render_overhead(thick, app, px_per_cm=PX_PER_CM),
                             args.repeats)
    h, w = half.image_bgr.shape[:2]
    print(f"half bed  {w} x {h} px at {PX_PER_CM} px/cm: {med:.3f} s per image"
          f" (first call: {first:.2f} s)")
    cam = OnboardCamera(height_cm=70.0)
    _, med, _ = timed(lambda: render_onboard(half, cam, 75.0, 75.0), max(args.repeats, 5))
    print(f"on-board  {cam.resolution[0]} x {cam.resolution[1]} px from {cam.height_cm:g} cm:"
          f" {med * 1000:.1f} ms per view")

    if args.cycle_days > 0:
        cyc = GardenSimulator(placement, params, seed=args.seed)
        cyc_app = GardenAppearance(args.seed)
        t_sim = t_render = 0.0
        for _ in range(args.cycle_days):
            t0 = time.perf_counter()
            cyc.step()
            state = cyc.state()
            t1 = time.perf_counter()
            render_overhead(state, cyc_app, px_per_cm=PX_PER_CM)
            t_render += time.perf_counter() - t1
            t_sim += t1 - t0
        print(f"cycle     {args.cycle_days} days, half bed at {PX_PER_CM} px/cm: rendering"
              f" {t_render:.1f} s ({t_render / args.cycle_days:.3f} s per image),"
              f" simulator {t_sim:.1f} s")

    if args.save_example is not None:
        args.save_example.mkdir(parents=True, exist_ok=True)
        example = combine_halves(grown, thick)
        ex = render_overhead(example, GardenAppearance(args.seed), size_px=PAPER_FULL_BED_PX)
        img_path = args.save_example / "render_example.png"
        lab_path = args.save_example / "render_labels.png"
        cv2.imwrite(str(img_path), ex.image_bgr)
        cv2.imwrite(str(lab_path), cv2.cvtColor(ex.label_rgb(), cv2.COLOR_RGB2BGR))
        print(f"wrote {img_path} and {lab_path} (left half: day {args.day} as simulated;"
              f" right half: radii x{args.scale:g})")


if __name__ == "__main__":
    main()
