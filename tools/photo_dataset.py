#!/usr/bin/env python3
"""Real overhead photos with corrected masks, as training data for the segmentation model.

Every shipped model was trained and scored on twin renders only. To train on the real bed,
photograph it with the overhead camera, let the current model label each photo
(`polyprune segment photo.jpg --out mask.png`), correct the mask with
`tools/aggregate_labels.py` (propose, review regions.json, apply), and list the pairs in a
manifest:

    {"photos": [{"image": "day30.jpg", "mask": "day30_corrected.png",
                 "px_per_cm": [11.59, 10.87], "day": 30, "garden": "bed-a"}]}

(paths relative to the manifest; px_per_cm: one value or x and y, the photo's scale on the
bed, as the camera calibration gives it). This tool reduces each pair to the model's scale
(area for the image, nearest for the mask) and cuts it into tiles of the twin samples' size
(a 150 cm bed half at the model's scale), so the file it writes joins the rendered data:

    python tools/photo_dataset.py photos/manifest.json --out runs/photos.npz
    python tools/train_segmentation.py --init-from runs/segmentation_s6/checkpoint.pt \\
        --extra-data runs/photos.npz --run runs/segmentation_photos --export models/segmentation

Their cycle names start with "photo-": the held-out guard (tools/heldout.py), which is about
twin gardens, does not apply to them; the training card counts them apart. Score a model on
photos it was not trained on: keep some gardens' photos out of the manifest.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from edge.errors import UserError
from edge.perception.cli import read_image
from edge.perception.segmentation import DEFAULT_MODEL
from tools.aggregate_labels import mask_to_labels
from tools.seg.data import PHOTO_CYCLE_PREFIX, Sample, save_samples

HALF_BED_CM = 150.0


def tile_origins(length: int, tile: int) -> list[int]:
    """Tile starts covering `length` px with tiles of `tile` px, the last flush with the
    end (tiles overlap rather than leave a strip)."""
    if length < tile:
        return []
    starts = list(range(0, length - tile + 1, tile))
    if starts[-1] + tile < length:
        starts.append(length - tile)
    return starts


def photo_samples(entry: dict, base: Path, model_px_per_cm: float, tile_px: int
                  ) -> list[Sample]:
    """One manifest entry as model-scale tiles of its image and corrected mask."""
    for key in ("image", "mask", "px_per_cm", "day", "garden"):
        if key not in entry:
            raise UserError(f"manifest entry {entry} has no {key!r}")
    image = read_image(base / entry["image"])
    labels = mask_to_labels(read_image(base / entry["mask"]))
    if labels.shape != image.shape[:2]:
        raise UserError(f"mask {entry['mask']} is {labels.shape[::-1]} px, image"
                        f" {entry['image']} is {image.shape[1::-1]} px")
    scale = entry["px_per_cm"]
    sx, sy = (scale, scale) if isinstance(scale, (int, float)) else tuple(scale)
    if min(sx, sy) <= 0:
        raise UserError(f"{entry['image']}: px_per_cm must be positive, got {scale}")
    fx, fy = model_px_per_cm / sx, model_px_per_cm / sy
    size = (max(1, round(image.shape[1] * fx)), max(1, round(image.shape[0] * fy)))
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    small_labels = cv2.resize(labels, size, interpolation=cv2.INTER_NEAREST)
    rows, cols = tile_origins(size[1], tile_px), tile_origins(size[0], tile_px)
    if not rows or not cols:
        raise UserError(f"{entry['image']} is {size[0]} x {size[1]} px at the model's scale,"
                        f" smaller than one {tile_px} px tile (a {HALF_BED_CM:g} cm bed half)")
    rgb = cv2.cvtColor(small, cv2.COLOR_BGR2RGB)
    cycle = f"{PHOTO_CYCLE_PREFIX}{entry['garden']}"
    return [Sample(np.ascontiguousarray(rgb[y:y + tile_px, x:x + tile_px]),
                   np.ascontiguousarray(small_labels[y:y + tile_px, x:x + tile_px]),
                   int(entry["day"]), cycle)
            for y in rows for x in cols]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("manifest", type=Path)
    ap.add_argument("--out", type=Path, required=True, help="the .npz to write")
    ap.add_argument("--model", type=Path, default=DEFAULT_MODEL,
                    help="the model whose scale the tiles take (its card's px_per_cm)")
    args = ap.parse_args(argv)
    try:
        doc = json.loads(args.manifest.read_text())
        entries = doc["photos"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UserError(f"manifest {args.manifest} is unreadable or has no 'photos': {exc}"
                        ) from None
    px_per_cm = float(json.loads(args.model.with_suffix(".json").read_text())["px_per_cm"])
    tile_px = round(HALF_BED_CM * px_per_cm)
    samples = [s for e in entries
               for s in photo_samples(e, args.manifest.parent, px_per_cm, tile_px)]
    if not samples:
        raise UserError(f"manifest {args.manifest} lists no photos")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_samples(samples, args.out)
    print(f"wrote {len(samples)} tiles of {len(entries)} photos ({tile_px} px at"
          f" {px_per_cm:g} px/cm) to {args.out}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except UserError as exc:
        sys.exit(f"photo_dataset: {exc}")
