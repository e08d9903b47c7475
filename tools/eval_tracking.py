#!/usr/bin/env python3
"""Evaluate the bounding-disk trackers on a rendered 60-day cycle of the digital twin.

Grows a placement with the growth simulator (calibrated parameters, paper-20 by default),
renders each day's overhead label map with the twin camera at a reduced scale (3 px/cm by
default; the trackers work in cm at any scale), feeds the label maps day by day to each tracker
and compares with the true disks. Per tracker and per type it reports, over the days: the
paper's ACU and PPI, and the circle IoU against the true disks; the true disks' own ACU and
PPI are given as a reference row ("true"). Means skip undefined days (before a type shows).

With `--labels DIR`, the label maps are read from DIR/day_NNN.png instead (e.g. the
segmentation model's output on the rendered images of the same seed); the true disks still
come from the simulator run.

Outputs (with --out DIR): table.txt (the table), daily.csv (tracker, type, day, acu, ppi,
iou), fig3.png (ACU and PPI of BFS vs K-Means vs mixed for kale and cilantro, like the
paper's Fig. 3) and iou.png (circle IoU for the same types). `--sweep` also scores variants
of the mixed rule and of the limits, to justify the defaults.

`--held-out N` scores the first N held-out gardens of `tools/heldout.py` instead (never
rendered by a training run): per tracker the mean circle IoU over days 20-60 on each garden,
the mean and the worst garden, and per type the mean and the worst; `--model-labels` tracks
the segmentation model's labels (with the location prior from the previous day's true
disks) rather than the true ones.

    python tools/eval_tracking.py --out out/tracking [--px-per-cm 3] [--days 60] [--sweep]
    python tools/eval_tracking.py --held-out 10 [--model-labels]
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from drivers.sim import GardenAppearance, render_overhead
from edge.garden.report import Panel, plot_series
from edge.garden.sim import GardenSimulator
from edge.garden.state import Disk, Placement, load_placement
from edge.garden.types import ParameterSet, load_parameter_set, plant_catalog
from edge.tracking import (
    BFSConfig,
    BFSTracker,
    DiskTracker,
    KMeansConfig,
    KMeansTracker,
    LabelFrame,
    MixedRule,
    MixedTracker,
    TrackingLimits,
    read_label_png,
    score_day,
)

LARGE, SMALL = "kale", "cilantro"


@dataclass
class Cycle:
    """The rendered days: label frames and the true disks per day."""

    placement: Placement
    frames: list[LabelFrame]
    truth: list[dict[str, Disk]]


def render_cycle(placement: Placement, params: ParameterSet, days: int, px_per_cm: float,
                 seed: int) -> Cycle:
    sim = GardenSimulator(placement, params, seed=seed)
    appearance = GardenAppearance(seed)
    frames, truth = [], []
    for _ in range(days):
        sim.step()
        state = sim.state()
        f = render_overhead(state, appearance, px_per_cm=px_per_cm)
        frames.append(LabelFrame(f.labels, f.px_per_cm_x, f.px_per_cm_y, state.day))
        truth.append(dict(state.disks))
    return Cycle(placement, frames, truth)


def model_label_cycle(placement: Placement, params: ParameterSet, days: int, seed: int,
                      model_path: Path) -> Cycle:
    """A cycle whose label maps are the segmentation model's, as on the Pi (see
    tools/segment_cycle.segmented_days), with the true disks beside them."""
    from edge.perception.segmentation import SegmentationModel
    from tools.segment_cycle import segmented_days

    frames, truth = [], []
    for state, labels in segmented_days(placement, params, days, seed,
                                        SegmentationModel.load(model_path)):
        frames.append(LabelFrame.for_bed(labels, placement.bed, state.day))
        truth.append(dict(state.disks))
    return Cycle(placement, frames, truth)


def held_out_table(args: argparse.Namespace, params: ParameterSet) -> str:
    """Mean circle IoU over days 20-60 per tracker on each held-out garden, per type and on
    every tenth day (and the last): mean and worst garden."""
    from tools.heldout import held_out_gardens

    per_garden: dict[str, dict[str, float]] = {}
    per_type: dict[str, dict[str, list[float]]] = {}
    per_day: dict[str, dict[int, list[float]]] = {}
    report_days = sorted({*range(20, args.days + 1, 10), args.days} - set(range(20)))
    gardens = held_out_gardens(args.held_out)
    for g in gardens:
        t0 = time.perf_counter()
        cycle = (model_label_cycle(g.placement, params, args.days, g.seed, args.model)
                 if args.model_labels else
                 render_cycle(g.placement, params, args.days, args.px_per_cm, g.seed))
        for name, make in default_trackers(g.placement, params).items():
            rows, _ = evaluate(cycle, make())
            late = {t: r[19:] for t, r in rows.items()}  # days 20..
            per_garden.setdefault(name, {})[g.name] = means(
                [x for r in late.values() for x in r])[2]
            for t, r in late.items():
                per_type.setdefault(name, {}).setdefault(t, []).append(means(r)[2])
            for day in report_days:  # the garden's mean over its plants that day
                per_day.setdefault(name, {}).setdefault(day, []).append(
                    means([r[day - 1] for r in rows.values()])[2])
        print(f"  {g.name}: " + ", ".join(f"{n} {v[g.name]:.3f}" for n, v in per_garden.items())
              + f"  ({time.perf_counter() - t0:.0f} s)", flush=True)
    labels = "the segmentation model's labels" if args.model_labels else "true labels"
    lines = [f"circle IoU, days 20-{args.days}, {len(gardens)} held-out gardens, {labels}",
             f"{'tracker':<8}{'mean':>7}{'worst garden':>14}   per type: mean / worst"]
    for name, gardens in per_garden.items():
        worst = min(gardens.items(), key=lambda kv: kv[1])
        types = ", ".join(f"{t} {np.nanmean(v):.2f}/{np.nanmin(v):.2f}"
                          for t, v in per_type[name].items())
        lines.append(f"{name:<8}{np.nanmean(list(gardens.values())):>7.3f}"
                     f"{worst[1]:>8.3f} ({worst[0]})   {types}")
    lines += ["", "per day: mean / worst garden"]
    for name, days in per_day.items():
        lines.append(f"{name:<8}" + ", ".join(f"day {d} {np.nanmean(v):.3f}/{np.nanmin(v):.3f}"
                                              for d, v in days.items()))
    return "\n".join(lines)


def corrupt_labels(labels: np.ndarray, px_per_cm: float, rate: float, seed: int) -> np.ndarray:
    """A stand-in for segmentation errors until the model exists: blobs (about 1.5 cm across)
    of plant pixels given a wrong type (rate of the plant pixels), of plant pixels lost to
    soil (rate), and of soil labelled as some plant type (rate / 5 of the soil)."""
    rng = np.random.default_rng(seed)
    n_types = len(plant_catalog().types)
    out = labels.copy()
    plant = labels > 0

    def blobs(where: np.ndarray, fraction: float) -> tuple[np.ndarray, int, np.ndarray]:
        field = cv2.GaussianBlur(rng.standard_normal(labels.shape).astype(np.float32), (0, 0),
                                 max(0.5, 0.75 * px_per_cm))
        if not where.any() or fraction <= 0:
            return np.zeros(labels.shape, bool), 0, np.zeros(labels.shape, np.int32)
        cut = np.quantile(field[where], 1.0 - fraction)
        mask = (field > cut) & where
        n, comp = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
        return mask, n, comp

    swap, n, comp = blobs(plant, rate)
    new_type = rng.integers(1, n_types + 1, n).astype(np.uint8)
    out[swap] = new_type[comp[swap]]
    lost, _, _ = blobs(plant & ~swap, rate)
    out[lost] = 0
    ghost, n, comp = blobs(~plant, rate / 5)
    ghost_type = rng.integers(1, n_types + 1, n).astype(np.uint8)
    out[ghost] = ghost_type[comp[ghost]]
    return out


def with_noise(cycle: Cycle, rate: float, seed: int) -> Cycle:
    frames = [LabelFrame(corrupt_labels(f.labels, f.px_per_cm_x, rate, seed + f.day),
                         f.px_per_cm_x, f.px_per_cm_y, f.day) for f in cycle.frames]
    return Cycle(cycle.placement, frames, cycle.truth)


def with_predicted_labels(cycle: Cycle, folder: Path) -> Cycle:
    frames = []
    for f in cycle.frames:
        labels = read_label_png(folder / f"day_{f.day:03d}.png")
        frames.append(LabelFrame.for_bed(labels, cycle.placement.bed, f.day))
    return Cycle(cycle.placement, frames, cycle.truth)


Series = dict[str, dict[str, list[tuple[float, float, float]]]]  # type -> day list


def evaluate(cycle: Cycle, tracker: DiskTracker | None) -> tuple[dict, dict]:
    """Per type, per day (acu, ppi, iou); and counts of which tracker made each disk.
    tracker None scores the true disks themselves."""
    from edge.garden.state import GardenState, Stage

    per_type: dict[str, list[tuple[float, float, float]]] = {}
    used: dict[str, int] = {}
    for frame, truth in zip(cycle.frames, cycle.truth, strict=True):
        if tracker is None:
            stages = dict.fromkeys(truth, Stage.GROWTH)
            garden = GardenState(frame.day, cycle.placement, truth, stages)
        else:
            tracked = tracker.update(frame)
            garden = tracked.garden
            for name in tracked.tracker.values():
                used[name] = used.get(name, 0) + 1
        for name, s in score_day(frame, garden, truth).items():
            per_type.setdefault(name, []).append((s.acu, s.ppi, s.iou))
    return per_type, used


def means(rows: Sequence[tuple[float, float, float]]) -> tuple[float, float, float]:
    a = np.array(rows, dtype=np.float64).reshape(-1, 3)
    out = []
    for k in range(3):
        col = a[:, k][~np.isnan(a[:, k])]
        out.append(float(col.mean()) if col.size else math.nan)
    return out[0], out[1], out[2]


def table(results: dict[str, dict[str, list]], types: Sequence[str]) -> str:
    lines = [f"{'tracker':<8} {'type':<14} {'ACU':>6} {'PPI':>6} {'IoU':>6} {'IoU31+':>7}",
             "-" * 52]
    for tracker, per_type in results.items():
        for name in [*types, "ALL"]:
            rows = (per_type[name] if name != "ALL"
                    else [r for t in types for r in per_type[t]])
            acu, ppi, iou = means(rows)
            late = (per_type[name][30:] if name != "ALL"
                    else [r for t in types for r in per_type[t][30:]])
            iou_late = means(late)[2] if late else math.nan
            lines.append(f"{tracker:<8} {name:<14} {acu:>6.3f} {ppi:>6.3f} {iou:>6.3f}"
                         f" {iou_late:>7.3f}")
        lines.append("")
    return "\n".join(lines)


def overall(per_type: dict[str, list]) -> tuple[float, float, float]:
    return means([r for rows in per_type.values() for r in rows])


def default_trackers(placement: Placement, params: ParameterSet
                     ) -> dict[str, Callable[[], DiskTracker]]:
    return {
        "bfs": lambda: BFSTracker(placement, params),
        "kmeans": lambda: KMeansTracker(placement, params),
        "mixed": lambda: MixedTracker(placement, params),
    }


def sweep_variants(placement: Placement, params: ParameterSet
                   ) -> dict[str, Callable[[], DiskTracker]]:
    """Variants of the rule and the limits, each scored over the whole cycle."""
    p, q = placement, params
    v: dict[str, Callable[[], DiskTracker]] = {
        "bfs paper rule (occluders count)": lambda: BFSTracker(
            p, q, config=BFSConfig(occluder_weight=1.0)),
        "bfs occluders half weight": lambda: BFSTracker(
            p, q, config=BFSConfig(occluder_weight=0.5)),
        "bfs ring 1 cm": lambda: BFSTracker(p, q, config=BFSConfig(ring_width_cm=1.0)),
        "bfs 1.1x growth clamp": lambda: BFSTracker(
            p, q, TrackingLimits(max_growth_ratio=1.1)),
        "bfs shrink 0.85": lambda: BFSTracker(p, q, TrackingLimits(min_shrink_ratio=0.85)),
        "bfs seed offset 0.5 r": lambda: BFSTracker(
            p, q, TrackingLimits(max_seed_offset_fraction=0.5)),
        "bfs centre blend 1.0": lambda: BFSTracker(p, q, TrackingLimits(center_blend=1.0)),
        "bfs no seed-offset rule": lambda: BFSTracker(
            p, q, TrackingLimits(max_seed_offset_fraction=None)),
        "kmeans plain cv2": lambda: KMeansTracker(p, q, config=KMeansConfig(size_aware=False)),
        "kmeans ungated": lambda: KMeansTracker(p, q, config=KMeansConfig(gate=False)),
        "kmeans ungated plain cv2": lambda: KMeansTracker(
            p, q, config=KMeansConfig(gate=False, size_aware=False)),
        "kmeans radius about centroid": lambda: KMeansTracker(
            p, q, config=KMeansConfig(radius_about_prior=False)),
        "kmeans quantile 1.0": lambda: KMeansTracker(
            p, q, config=KMeansConfig(radius_quantile=1.0)),
        "kmeans quantile 0.95": lambda: KMeansTracker(
            p, q, config=KMeansConfig(radius_quantile=0.95)),
    }
    for min_type in (0.0, 25.0):
        for occ in (0.1, 0.25, 1.0):
            for min_r in (0.0, 10.0):
                v[f"mixed r_max>={min_type:g} r>={min_r:g} occ<={occ:g}"] = (
                    lambda t=min_type, o=occ, r=min_r: MixedTracker(
                        p, q, rule=MixedRule(0, r, t, o)))
    for last in (10, 20):
        v[f"mixed K-Means up to day {last}"] = (
            lambda d=last: MixedTracker(p, q, rule=MixedRule(d, math.inf, math.inf, 0.0)))
    return v


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--placement", default="paper-20")
    ap.add_argument("--params", default="calibrated")
    ap.add_argument("--days", type=int, default=60)
    ap.add_argument("--px-per-cm", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--labels", type=Path, default=None,
                    help="folder of predicted label maps day_NNN.png (default: ground truth)")
    ap.add_argument("--noise", type=float, default=0.0,
                    help="corrupt the label maps with synthetic segmentation errors at this"
                         " rate (0..1; e.g. 0.1), a stand-in for the segmentation model")
    ap.add_argument("--out", type=Path, default=None, help="folder for table, CSV and plots")
    ap.add_argument("--sweep", action="store_true", help="also score rule and limit variants")
    ap.add_argument("--held-out", type=int, default=None, metavar="N",
                    help="score the first N held-out gardens (tools/heldout.py) instead")
    ap.add_argument("--model-labels", action="store_true",
                    help="with --held-out: track the segmentation model's labels")
    ap.add_argument("--model", type=Path, default=None,
                    help="segmentation model for --model-labels (default: the shipped one)")
    args = ap.parse_args()
    params = load_parameter_set(args.params)
    if args.held_out is not None:
        if args.model is None:
            from edge.perception.segmentation import DEFAULT_MODEL
            args.model = DEFAULT_MODEL
        print(held_out_table(args, params))
        return
    if args.model_labels:
        ap.error("--model-labels needs --held-out")
    placement = load_placement(args.placement)
    t0 = time.perf_counter()
    cycle = render_cycle(placement, params, args.days, args.px_per_cm, args.seed)
    print(f"rendered {args.days} days at {args.px_per_cm:g} px/cm in"
          f" {time.perf_counter() - t0:.1f} s")
    if args.labels is not None:
        cycle = with_predicted_labels(cycle, args.labels)
        print(f"label maps from {args.labels}")
    if args.noise > 0:
        cycle = with_noise(cycle, args.noise, args.seed)
        print(f"label maps corrupted with synthetic segmentation errors at rate {args.noise:g}")
    types = placement.type_names
    results: dict[str, dict[str, list]] = {}
    for name, make in default_trackers(placement, params).items():
        t0 = time.perf_counter()
        per_type, used = evaluate(cycle, make())
        results[name] = per_type
        print(f"{name}: {time.perf_counter() - t0:.1f} s for {args.days} days;"
              f" disks by {dict(sorted(used.items()))}")
    results["true"], _ = evaluate(cycle, None)
    text = table(results, types)
    print(text)
    if args.sweep:
        print(f"{'variant':<42} {'ACU':>6} {'PPI':>6} {'IoU':>6} {'IoU31+':>7}")
        for name, make in sweep_variants(placement, params).items():
            per_type, _ = evaluate(cycle, make())
            acu, ppi, iou = overall(per_type)
            late = means([r for rows in per_type.values() for r in rows[30:]])[2]
            print(f"{name:<42} {acu:>6.3f} {ppi:>6.3f} {iou:>6.3f} {late:>7.3f}", flush=True)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "table.txt").write_text(text + "\n")
        with (args.out / "daily.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["tracker", "type", "day", "acu", "ppi", "iou"])
            for tracker, per_type in results.items():
                for name, rows in per_type.items():
                    for day, (acu, ppi, iou) in enumerate(rows, start=1):
                        w.writerow([tracker, name, day, f"{acu:.4f}", f"{ppi:.4f}",
                                    f"{iou:.4f}"])
        write_plots(results, args.out)
        print(f"wrote {args.out}/table.txt, daily.csv, fig3.png, iou.png")


def _curve(rows: list[tuple[float, float, float]], k: int) -> list[float]:
    """One metric over the days (NaN where undefined: left out of the plot)."""
    return [r[k] for r in rows]


def write_plots(results: dict[str, dict[str, list]], out: Path) -> None:
    """fig3.png: ACU and PPI per tracker for a large and a small type; iou.png: circle IoU."""
    trackers = [t for t in ("bfs", "kmeans", "mixed", "true") if t in results]
    panels = []
    for type_name in (LARGE, SMALL):
        for k, metric in ((0, "ACU"), (1, "PPI")):
            panels.append(Panel(f"{type_name} {metric}", f"{metric} (0-1)",
                                {t: _curve(results[t][type_name], k) for t in trackers}))
    plot_series(out / "fig3.png", panels, size_px=(560, 360))
    plot_series(out / "iou.png", [
        Panel(f"{type_name} circle IoU vs true disks", "circle IoU (0-1)",
              {t: _curve(results[t][type_name], 2) for t in trackers if t != "true"})
        for type_name in (LARGE, SMALL)
    ], size_px=(560, 360))


if __name__ == "__main__":
    main()
