#!/usr/bin/env python3
"""Evaluate the segmentation model on held-out rendered days, with and without the prior.

A cycle the model never saw (its own seed, a seed placement of the protocol not used in
training) is grown on the calibrated simulator and rendered by the twin camera at 11.6
px/cm on days 20, 30, 40, 50 and 60. Each image is segmented as on the Pi (reduced to the
model's scale); the ground truth is the renderer's exact label map at the same scale. The
prior is built from the previous day's true disks. Mean IoU is over the labels present in
the truth or the prediction (background included), as in the paper.

    python tools/eval_segmentation.py [--model models/segmentation.onnx] [--update-card]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from drivers.sim import GardenAppearance, render_overhead
from edge.garden.placement import random_placement
from edge.garden.sim import GardenSimulator
from edge.garden.types import load_parameter_set, plant_catalog
from edge.perception.prior import LocationPrior
from edge.perception.segmentation import DEFAULT_MODEL, SegmentationModel

CAMERA_PX_PER_CM = 11.6


def iou_per_class(pred: np.ndarray, truth: np.ndarray, n_classes: int) -> dict[int, float]:
    """IoU of each label present in either map."""
    idx = truth.astype(np.int64) * n_classes + pred.astype(np.int64)
    conf = np.bincount(idx.ravel(), minlength=n_classes * n_classes).reshape(n_classes, n_classes)
    tp = np.diag(conf).astype(float)
    union = conf.sum(0) + conf.sum(1) - tp
    return {c: float(tp[c] / union[c]) for c in range(n_classes) if union[c] > 0}


def evaluate(model: SegmentationModel, days: list[int], seed: int,
             params_name: str = "calibrated") -> dict[int, dict[str, object]]:
    params = load_parameter_set(params_name)
    placement = random_placement(plant_catalog().names, np.random.default_rng(seed),
                                 name=f"held-out-{seed}")
    sim = GardenSimulator(placement, params, seed)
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
                ious = iou_per_class(seg.labels, truth, n)
                row[name] = {"mean_iou": float(np.mean(list(ious.values()))),
                             "per_class": {model.card.classes[c]: round(v, 4)
                                           for c, v in ious.items()}}
            out[sim.day] = row
        previous = sim.state()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    ap.add_argument("--days", default="20,30,40,50,60")
    ap.add_argument("--seed", type=int, default=987654, help="held-out cycle and placement seed")
    ap.add_argument("--update-card", action="store_true", help="write the figures to the card")
    ap.add_argument("--flip-tta", action="store_true",
                    help="average each tile with its mirror image (as perception.flip_tta)")
    args = ap.parse_args()
    days = [int(d) for d in args.days.split(",")]
    model = SegmentationModel.load(args.model, flip_tta=args.flip_tta)
    res = evaluate(model, days, args.seed)
    classes = model.card.classes
    print(f"model {args.model.name}, held-out cycle seed {args.seed}, mean IoU over labels present")
    print(f"{'day':>4}{'no prior':>10}{'prior':>8}   per-class IoU without / with prior")
    for day, row in res.items():
        a, b = row["no_prior"], row["prior"]
        per = " ".join(f"{c[:6]} {a['per_class'].get(c, float('nan')):.2f}/"
                       f"{b['per_class'].get(c, float('nan')):.2f}"
                       for c in classes if c in a["per_class"] or c in b["per_class"])
        print(f"{day:>4}{a['mean_iou']:>10.3f}{b['mean_iou']:>8.3f}   {per}")
    if args.update_card:
        card_path = args.model.with_suffix(".json")
        card = json.loads(card_path.read_text())
        key = "held_out_mean_iou_flip_tta" if args.flip_tta else "held_out_mean_iou"
        card.setdefault("metrics", {})[key] = {
            "protocol": "tools/eval_segmentation.py: unseen cycle seed and placement"
                        f" {args.seed}, calibrated simulator, twin camera at 11.6 px/cm,"
                        " compared at model scale; mean over labels present"
                        + (", each tile averaged with its mirror image" if args.flip_tta
                           else ""),
            "days": {str(d): {"no_prior": round(r["no_prior"]["mean_iou"], 4),
                              "prior": round(r["prior"]["mean_iou"], 4)}
                     for d, r in res.items()},
            "per_class_day30": res.get(30, {}).get("prior", {}).get("per_class", {}),
        }
        card_path.write_text(json.dumps(card, indent=2) + "\n")
        print(f"updated {card_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
