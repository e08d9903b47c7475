#!/usr/bin/env python3
"""Benchmark the bounding-disk trackers: seconds per day on a full-bed 3478 x 1630 label map.

The garden: the paper-20 placement (20 plants) spread over the whole 300 x 150 cm bed (seed
x doubled), grown with the simulator (calibrated parameters) to `--day`, rendered by the twin
camera at the paper's full-bed crop (3478 x 1630 px, 11.59 x 10.87 px/cm). Each tracker
resumes from the true state of the day before and tracks the day; the median of `--repeats`
runs is printed, in seconds per day (the simulator's one-day prediction included).

REFERENCE BASELINE (in this script only, never used by the product): a per-pixel Python BFS
like the research code's. From each plant's prior centre pixel it visits pixels one at a time
through a queue (8-neighbours, within the maximum radius), layer by layer; after the minimum
radius it stops at the first layer in which fewer than 10 % of the newly reached pixels are of
the plant's type. It is given the same search bounds as our BFS and timed on the same day;
with `--baseline-plants N` only the first N plants (by placement order) are run and the time
is extrapolated to all plants by the ratio of their search-disk areas (pixels), which is said
in the output. The speed-up is baseline seconds per day over our BFS seconds per day.

    python tools/bench_tracking.py [--day 40] [--repeats 3] [--baseline-plants 20]
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections import deque

import numpy as np

from drivers.sim import PAPER_FULL_BED_PX, GardenAppearance, render_overhead
from edge.garden.sim import GardenSimulator
from edge.garden.state import Bed, GardenState, Placement, Plant, load_placement
from edge.garden.types import load_parameter_set, plant_catalog
from edge.tracking import BFSTracker, DiskTracker, KMeansTracker, LabelFrame, MixedTracker
from edge.tracking.base import SearchBounds
from edge.tracking.labels import ids_to_rgb, rgb_to_ids


def full_bed_placement(name: str) -> Placement:
    """The placement's plants on the whole 300 x 150 cm bed (x doubled)."""
    half = load_placement(name)
    plants = tuple(Plant(p.id, p.type, (2.0 * p.seed_cm[0], p.seed_cm[1])) for p in half.plants)
    return Placement(Bed(2.0 * half.bed.width_cm, half.bed.height_cm), plants, f"{name}-full")


def per_pixel_bfs(labels: np.ndarray, sx: float, sy: float, prior: GardenState,
                  bounds: SearchBounds, plant_ids: list[str]) -> dict[str, float]:
    """REFERENCE BASELINE: the research code's style of per-pixel Python BFS (radius, cm)."""
    catalog = plant_catalog()
    rows, cols = labels.shape
    out = {}
    for pid in plant_ids:
        plant = prior.placement.plant(pid)
        type_id = catalog.label_id(plant.type)
        cx_cm, cy_cm = prior.disks[pid].center_cm
        c0 = min(cols - 1, max(0, int(cx_cm * sx)))
        r0 = min(rows - 1, max(0, int(cy_cm * sy)))
        s = 0.5 * (sx + sy)
        min_px, max_px = bounds.lower_cm[pid] * s, bounds.upper_cm[pid] * s
        visited = np.zeros((rows, cols), dtype=bool)
        visited[r0, c0] = True
        layer = deque([(r0, c0)])
        depth = 0
        radius_px = max_px
        while layer:
            nxt: deque[tuple[int, int]] = deque()
            hits = 0
            for r, c in layer:
                if labels[r, c] == type_id:
                    hits += 1
                for dr in (-1, 0, 1):
                    for dc in (-1, 0, 1):
                        rr, cc = r + dr, c + dc
                        if (0 <= rr < rows and 0 <= cc < cols and not visited[rr, cc]
                                and math.hypot(rr - r0, cc - c0) <= max_px):
                            visited[rr, cc] = True
                            nxt.append((rr, cc))
            if depth >= min_px and hits < 0.1 * len(layer):
                radius_px = depth
                break
            layer = nxt
            depth += 1
        out[pid] = radius_px / s
    return out


def timed(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--placement", default="paper-20")
    ap.add_argument("--params", default="calibrated")
    ap.add_argument("--day", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--baseline-plants", type=int, default=None,
                    help="run the per-pixel baseline on this many plants and extrapolate")
    args = ap.parse_args()
    placement = full_bed_placement(args.placement)
    params = load_parameter_set(args.params)
    sim = GardenSimulator(placement, params, seed=args.seed)
    sim.run(args.day - 1)
    prior = sim.state()
    sim.step()
    today = sim.state()
    t0 = time.perf_counter()
    frame_px = render_overhead(today, GardenAppearance(args.seed), size_px=PAPER_FULL_BED_PX)
    print(f"rendered the full bed ({frame_px.labels.shape[1]} x {frame_px.labels.shape[0]} px,"
          f" {len(placement.plants)} plants, day {args.day}) in"
          f" {time.perf_counter() - t0:.1f} s")
    frame = LabelFrame(frame_px.labels, frame_px.px_per_cm_x, frame_px.px_per_cm_y, today.day)

    trackers: dict[str, DiskTracker] = {
        "bfs": BFSTracker(placement, params),
        "kmeans": KMeansTracker(placement, params),
        "mixed": MixedTracker(placement, params),
    }
    seconds = {}
    for name, tracker in trackers.items():
        def run(t: DiskTracker = tracker) -> None:
            t.resume(prior)
            t.update(frame)
        run()  # warm-up
        seconds[name] = timed(run, args.repeats)
    bfs = trackers["bfs"]
    t0 = time.perf_counter()
    bounds = bfs.bounds(prior, 1)
    predict_s = time.perf_counter() - t0
    for name, s in seconds.items():
        print(f"{name:<8} {s:8.3f} s per day")
    print(f"         (of which the simulator's one-day prediction: {predict_s:.3f} s)")
    rgb = ids_to_rgb(frame.labels)
    to_ids_s = timed(lambda: rgb_to_ids(rgb), max(3, args.repeats))
    print(f"label colours to ids (rgb_to_ids, the full bed): {to_ids_s:.3f} s,"
          f" {to_ids_s / seconds['bfs']:.0%} of a BFS day")

    ids = [p.id for p in placement.plants]
    subset = ids if args.baseline_plants is None else ids[: max(1, args.baseline_plants)]
    t0 = time.perf_counter()
    base = per_pixel_bfs(frame.labels, frame.px_per_cm_x, frame.px_per_cm_y, prior, bounds,
                         subset)
    base_s = time.perf_counter() - t0
    area = {pid: bounds.upper_cm[pid] ** 2 for pid in ids}
    scale = sum(area.values()) / sum(area[pid] for pid in subset)
    base_day = base_s * scale + predict_s
    note = ("" if len(subset) == len(ids) else
            f" (run on {len(subset)} of {len(ids)} plants, extrapolated by search-disk area"
            f" x{scale:.2f})")
    print(f"REFERENCE per-pixel Python BFS: {base_day:.2f} s per day{note}, prediction included")
    print(f"speed-up of our BFS over the per-pixel BFS: {base_day / seconds['bfs']:.0f}x")
    ours = bfs.state.garden.disks
    diffs = [abs(base[pid] - ours[pid].radius_cm) for pid in subset]
    print(f"radius difference baseline vs our BFS (cm; ours counts other types' pixels as"
          f" unknown and applies the day's limits): median {statistics.median(diffs):.2f},"
          f" max {max(diffs):.2f}")


if __name__ == "__main__":
    main()
