#!/usr/bin/env python3
"""Evaluate the segmentation model on held-out rendered days, with and without the prior.

The held-out gardens (`tools/heldout.py`: ten placements and seeds that the training tools
refuse) are grown on the calibrated simulator and rendered by the twin camera at 11.6
px/cm on days 20, 30, 40, 50 and 60; every figure is printed as the mean and the worst
garden. Each image is segmented as on the Pi (reduced to the
model's scale); the ground truth is the renderer's exact label map at the same scale. The
prior is built from the previous day's true disks. Mean IoU is over the labels present in
the truth or the prediction (background included), as in the paper.

    python tools/eval_segmentation.py [--model models/segmentation.onnx] [--gardens 10]
                                      [--update-card]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from drivers.sim import PX_PER_CM, GardenAppearance, render_overhead
from edge.garden.sim import GardenSimulator
from edge.garden.types import load_parameter_set
from edge.perception.prior import LocationPrior
from edge.perception.segmentation import DEFAULT_MODEL, SegmentationModel
from tools.heldout import HeldOutGarden, held_out_gardens

CAMERA_PX_PER_CM = PX_PER_CM  # the twin camera's, the paper's scale


def overlap_px(pred: np.ndarray, truth: np.ndarray, n_classes: int
               ) -> dict[int, tuple[int, int, int]]:
    """Per label present in either map: (intersection, union, truth) in pixels."""
    idx = truth.astype(np.int64) * n_classes + pred.astype(np.int64)
    conf = np.bincount(idx.ravel(), minlength=n_classes * n_classes).reshape(n_classes, n_classes)
    tp = np.diag(conf)
    union = conf.sum(0) + conf.sum(1) - tp
    in_truth = conf.sum(1)
    return {c: (int(tp[c]), int(union[c]), int(in_truth[c])) for c in range(n_classes)
            if union[c] > 0}


def ious(counts: dict[int, tuple[int, int, int]]) -> dict[int, float]:
    """IoU of each label of `overlap_px`'s counts."""
    return {c: tp / union for c, (tp, union, _) in counts.items()}


def iou_per_class(pred: np.ndarray, truth: np.ndarray, n_classes: int) -> dict[int, float]:
    """IoU of each label present in either map."""
    return ious(overlap_px(pred, truth, n_classes))


def evaluate(model: SegmentationModel, days: list[int], garden: HeldOutGarden,
             params_name: str = "calibrated") -> dict[int, dict[str, object]]:
    """Per day: mean IoU and per-class IoU without and with the prior, on one garden."""
    params = load_parameter_set(params_name)
    seed = garden.seed
    sim = GardenSimulator(garden.placement, params, seed)
    appearance = GardenAppearance(seed)
    n = model.n_classes
    out: dict[int, dict[str, object]] = {}
    previous = sim.state()
    for _ in range(max(days)):
        sim.step()
        if sim.day in days:
            frame = render_overhead(sim.state(), appearance, day=sim.day,
                                    px_per_cm=CAMERA_PX_PER_CM, seed=seed)
            row: dict[str, object] = {}
            for name, prior in (("no_prior", None),
                                ("prior", LocationPrior.from_state(previous, params))):
                seg = model.segment(frame.image_bgr, CAMERA_PX_PER_CM, prior)
                h, w = seg.labels.shape
                truth = cv2.resize(frame.labels, (w, h), interpolation=cv2.INTER_NEAREST)
                counts = overlap_px(seg.labels, truth, n)
                per_class = ious(counts)
                in_truth = {c for c, (_, _, px) in counts.items() if px > 0}
                row[name] = {"mean_iou": float(np.mean(list(per_class.values()))),
                             # the other convention: a class absent from the truth is not
                             # scored, even where the model predicted it
                             "mean_iou_truth_classes": float(np.mean(
                                 [v for c, v in per_class.items() if c in in_truth])),
                             "per_class": {model.card.classes[c]: round(v, 4)
                                           for c, v in per_class.items()},
                             # (intersection, union, truth) px, for the other conventions
                             "per_class_px": {model.card.classes[c]: list(v)
                                              for c, v in counts.items()}}
            out[sim.day] = row
        previous = sim.state()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    ap.add_argument("--days", default="20,30,40,50,60")
    ap.add_argument("--gardens", type=int, default=10,
                    help="how many of the held-out gardens (tools/heldout.py) to score")
    ap.add_argument("--update-card", action="store_true", help="write the figures to the card")
    ap.add_argument("--flip-tta", action="store_true",
                    help="average each tile with its mirror image (as perception.flip_tta)")
    args = ap.parse_args()
    days = [int(d) for d in args.days.split(",")]
    model = SegmentationModel.load(args.model, flip_tta=args.flip_tta)
    gardens = held_out_gardens(args.gardens)
    results = {g.name: evaluate(model, days, g) for g in gardens}
    summary = summarise(results, days)
    print(f"model {args.model.name}, {len(gardens)} held-out gardens"
          f" ({gardens[0].seed}-{gardens[-1].seed}), mean IoU over labels present")
    print(f"{'day':>4}{'no prior: mean':>16}{'worst':>7}{'prior: mean':>13}{'worst':>7}"
          "   (prior, classes of the truth only: mean / worst)")
    for day in days:
        a, b = summary["days"][day]["no_prior"], summary["days"][day]["prior"]
        print(f"{day:>4}{a['mean']:>16.3f}{a['worst']:>7.3f}{b['mean']:>13.3f}{b['worst']:>7.3f}"
              f"   {b['mean_truth_classes']:.3f} / {b['worst_truth_classes']:.3f}")
    for day in (d for d in (30,) if d in days):
        print(f"day {day}, with the prior, per class: mean / worst over the gardens where it"
              " is in the truth or the prediction | where it is in the truth | pooled")
        for c, v in summary["per_class"][day].items():
            truth = ("   -  /   -  " if v["mean_truth_gardens"] is None else
                     f"{v['mean_truth_gardens']:.3f} / {v['worst_truth_gardens']:.3f}")
            print(f"  {c:<15}{v['mean']:.3f} / {v['worst']:.3f} ({v['gardens']:>2})"
                  f" | {truth} ({v['truth_gardens']:>2}) | {v['pooled']:.3f}")
    if args.update_card:
        card_path = args.model.with_suffix(".json")
        card = json.loads(card_path.read_text())
        key = "held_out_mean_iou_flip_tta" if args.flip_tta else "held_out_mean_iou"
        card.setdefault("metrics", {})[key] = {
            "protocol": f"tools/eval_segmentation.py: the {len(gardens)} held-out gardens of"
                        " tools/heldout.py, calibrated simulator, twin camera at 11.6 px/cm,"
                        " compared at model scale; mean over labels present; mean and worst"
                        " garden" + (", each tile averaged with its mirror image"
                                     if args.flip_tta else ""),
            "days": {str(d): summary["days"][d] for d in days},
            "per_class_day30": summary["per_class"].get(30, {}),
        }
        card_path.write_text(json.dumps(card, indent=2) + "\n")
        print(f"updated {card_path}")
    return 0


def summarise(results: dict[str, dict[int, dict[str, object]]],
              days: list[int]) -> dict[str, dict[int, dict[str, object]]]:
    """Mean and worst garden per day (both prior settings), and per class with the prior."""
    out: dict[str, dict[int, dict[str, object]]] = {"days": {}, "per_class": {}}
    for day in days:
        row: dict[str, object] = {}
        for key in ("no_prior", "prior"):
            values = [float(r[day][key]["mean_iou"]) for r in results.values()]  # type: ignore[index]
            truth_only = [float(r[day][key]["mean_iou_truth_classes"])  # type: ignore[index]
                          for r in results.values()]
            row[key] = {"mean": round(float(np.mean(values)), 4),
                        "worst": round(float(np.min(values)), 4),
                        "mean_truth_classes": round(float(np.mean(truth_only)), 4),
                        "worst_truth_classes": round(float(np.min(truth_only)), 4)}
        out["days"][day] = row
        # per class, three conventions: over the gardens where it is in the truth or the
        # prediction (a false alarm in a garden without it scores 0), over those where it is
        # in the truth, and pooled (all gardens' pixels as one image)
        per: dict[str, list[tuple[int, int, int]]] = {}
        for r in results.values():
            for c, v in r[day]["prior"]["per_class_px"].items():  # type: ignore[index]
                per.setdefault(c, []).append(tuple(v))
        out["per_class"][day] = {}
        for c, rows in per.items():
            any_ious = [tp / union for tp, union, _ in rows]
            truth_ious = [tp / union for tp, union, px in rows if px > 0]
            out["per_class"][day][c] = {
                "mean": round(float(np.mean(any_ious)), 4),
                "worst": round(float(np.min(any_ious)), 4), "gardens": len(any_ious),
                "mean_truth_gardens": round(float(np.mean(truth_ious)), 4) if truth_ious
                else None,
                "worst_truth_gardens": round(float(np.min(truth_ious)), 4) if truth_ious
                else None,
                "truth_gardens": len(truth_ious),
                "pooled": round(sum(r[0] for r in rows) / sum(r[1] for r in rows), 4)}
    return out


if __name__ == "__main__":
    sys.exit(main())
