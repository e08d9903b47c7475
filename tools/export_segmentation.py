#!/usr/bin/env python3
"""Re-export a trained segmentation model for speed, keeping its weights: its graph gives
logits (the app applies the softmax: onnxruntime's over the class axis was about 40 % of
a tile's time), and its int8 copy is quantised again, with uint8 activations and
per-channel int8 weights (onnxruntime's fast U8S8 kernels), calibrated on tiles rendered
from the model's own training gardens (never a held-out one).

Its upsampling is made constant (tools/seg/onnx_graph.constant_upsampling), so that
quantised tensors stay int8 through it. Needs the `train` extra's `onnx` (no torch).
Rewrites MODEL and MODEL_int8 with their cards (the fp32 card's `export` says what was
done), then prints how often the int8 and the fp32 copies agree on the calibration tiles'
pixels.

    python tools/export_segmentation.py [--model models/segmentation.onnx] [--cycles 2]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from edge.garden.placement import random_placement
from edge.garden.types import plant_catalog
from edge.perception.segmentation import DEFAULT_MODEL, LOGITS, SOFTMAX, SegmentationModel
from tools.heldout import refuse_held_out
from tools.seg.data import garden_seeds, render_cycle
from tools.seg.export import quantize_int8, write_card
from tools.seg.onnx_graph import LOGITS_NAME, constant_upsampling, strip_final_softmax


def calibration_tiles(card: dict, seed: int, cycles: int, days: list[int], tile_px: int
                      ) -> tuple[list[np.ndarray], list[int]]:
    """Normalised CHW tiles from the first `cycles` training gardens of data seed `seed`
    (as tools/seg/data.build_dataset placed them), and their garden seeds."""
    seeds = garden_seeds(cycles, seed)
    refuse_held_out("export_segmentation", seeds)
    mean = np.array(card["normalisation"]["mean"], np.float32)
    std = np.array(card["normalisation"]["std"], np.float32)
    rng = np.random.default_rng(seed)
    tiles = []
    for c, garden_seed in enumerate(seeds):
        placement = random_placement(plant_catalog().names, rng, name=f"train-{seed}-{c}")
        for sample in render_cycle(placement, garden_seed, days, card["px_per_cm"],
                                   pruned=c % 2 == 1):
            h, w = sample.labels.shape
            for y, x in ((0, 0), (h - tile_px, w - tile_px), ((h - tile_px) // 2, 0)):
                crop = sample.image_rgb[y:y + tile_px, x:x + tile_px].astype(np.float32)
                tiles.append(((crop / 255 - mean) / std).transpose(2, 0, 1))
    return tiles, seeds


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    ap.add_argument("--cycles", type=int, default=2, help="training gardens to calibrate on")
    ap.add_argument("--data-seed", type=int, default=1,
                    help="the training data seed whose gardens to render (default 1: the"
                         " shipped model's stage-4 data)")
    ap.add_argument("--days", default="20,30,40,50,60")
    args = ap.parse_args()
    card_path = args.model.with_suffix(".json")
    card = json.loads(card_path.read_text())
    if card["onnx"].get("output_layout") == SOFTMAX:
        strip_final_softmax(args.model, args.model, LOGITS_NAME)  # read whole, then written
        card["onnx"].update(output=LOGITS_NAME, output_layout=LOGITS)
        card["export"] = ("tools/export_segmentation.py: the final softmax removed from the"
                          " exported graph (weights unchanged); the app applies it")
        write_card(card_path, card)
        print(f"{args.model}: the graph now gives logits")
    if card["onnx"].get("side_multiple_px", 1) == 1:
        # rewritten in place (the graph is read whole first); the same outputs on tiles
        multiple = constant_upsampling(args.model, args.model, card["tile_px"])
        if multiple > 1:
            card["onnx"]["side_multiple_px"] = multiple
            card["export"] = "; ".join(filter(None, [
                card.get("export"),
                "tools/export_segmentation.py: upsampling by constant factors instead of"
                " sizes read from other tensors at run time (weights and outputs unchanged on"
                f" sides that are multiples of {multiple} px)"]))
            write_card(card_path, card)
            print(f"{args.model}: upsampling by constant factors; sides must be multiples"
                  f" of {multiple} px")
    days = [int(d) for d in args.days.split(",")]
    tiles, seeds = calibration_tiles(card, args.data_seed, args.cycles, days, card["tile_px"])
    int8_path = args.model.with_name(args.model.stem + "_int8.onnx")
    quantize_int8(args.model, int8_path, tiles)
    card8 = {**card, "name": int8_path.stem, "onnx": {**card["onnx"], "file": int8_path.name},
             "quantisation": "static QDQ, uint8 activations, per-channel int8 weights,"
                             f" calibrated on {len(tiles)} tiles of training gardens {seeds}"
                             " (tools/export_segmentation.py)"}
    card8.pop("export", None)
    card8["metrics"] = {k: v for k, v in card8.get("metrics", {}).items() if k == "benchmark"}
    write_card(int8_path.with_suffix(".json"), card8)
    fp32, int8 = SegmentationModel.load(args.model), SegmentationModel.load(int8_path)
    batch = np.stack(tiles)
    agree = float((fp32._infer(batch).argmax(1) == int8._infer(batch).argmax(1)).mean())
    print(f"wrote {int8_path}: int8 and fp32 agree on {agree:.1%} of the pixels of the"
          f" {len(tiles)} calibration tiles; score it with tools/eval_segmentation.py"
          f" --model {int8_path} --update-card")
    return 0


if __name__ == "__main__":
    sys.exit(main())
