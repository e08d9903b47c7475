#!/usr/bin/env python3
"""Data aggregation (seed paper, section IV): let a person correct a predicted mask.

`propose` finds the contour sub-regions of a predicted mask (connected regions of one
label, at least `--min-area-px` pixels), writes a crop of the image with each region
outlined and `regions.json` listing them with their predicted label and an empty
`corrected_label` for the reviewer. `apply` reads the reviewed `regions.json` and writes the
corrected training mask: every region whose `corrected_label` is set is relabelled.

    python tools/aggregate_labels.py propose IMAGE MASK.png --out review/
    (edit review/regions.json: set "corrected_label" to a class name, e.g. "kale")
    python tools/aggregate_labels.py apply review/ --out corrected_mask.png
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from edge.errors import UserError
from edge.garden.types import plant_catalog
from edge.perception.cli import colour_mask, read_image


def mask_to_labels(mask_bgr: np.ndarray) -> np.ndarray:
    """A colour mask (BGR, the paper's label colours) to label ids; unknown colours refused."""
    cat = plant_catalog()
    palette = [cat.background_rgb, *[t.label_rgb for t in cat.types]]
    rgb = mask_bgr[..., ::-1].astype(np.int32)
    key = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
    labels = np.full(key.shape, 255, np.uint8)
    for i, (r, g, b) in enumerate(palette):
        labels[key == ((r << 16) | (g << 8) | b)] = i
    if (labels == 255).any():
        y, x = np.argwhere(labels == 255)[0]
        raise UserError(f"mask pixel ({x}, {y}) has colour {tuple(rgb[y, x])}, not a label colour")
    return labels


def propose(image_path: Path, mask_path: Path, out: Path, min_area_px: int) -> int:
    image = read_image(image_path)
    labels = mask_to_labels(read_image(mask_path))
    if labels.shape != image.shape[:2]:
        raise UserError(f"mask {mask_path} is {labels.shape[::-1]} px, image is"
                        f" {image.shape[1::-1]} px")
    out.mkdir(parents=True, exist_ok=True)
    names = ["background", *plant_catalog().names]
    regions = []
    for label in np.unique(labels):
        if label == 0:
            continue
        count, comp, stats, _ = cv2.connectedComponentsWithStats((labels == label).astype(np.uint8))
        for c in range(1, count):
            x, y, w, h, area = (int(v) for v in stats[c])
            if area < min_area_px:
                continue
            rid = f"r{len(regions):04d}"
            region_mask = (comp == c).astype(np.uint8)
            np.save(out / f"{rid}.npy", np.packbits(region_mask))
            pad = 10
            x0, y0 = max(0, x - pad), max(0, y - pad)
            x1, y1 = min(image.shape[1], x + w + pad), min(image.shape[0], y + h + pad)
            crop = image[y0:y1, x0:x1].copy()
            contours, _ = cv2.findContours(region_mask[y0:y1, x0:x1], cv2.RETR_EXTERNAL,
                                           cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(crop, contours, -1, (255, 255, 255), 1)
            cv2.imwrite(str(out / f"{rid}.png"), crop)
            regions.append({"id": rid, "predicted_label": names[label], "area_px": area,
                            "bbox_px": [x, y, w, h], "corrected_label": None})
    cv2.imwrite(str(out / "image.png"), image)
    doc = {"image": "image.png", "shape_hw": list(labels.shape), "classes": names,
           "regions": regions}
    (out / "regions.json").write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {len(regions)} regions for review to {out}/regions.json")
    return 0


def apply(review: Path, out: Path, base_mask: Path | None) -> int:
    try:
        doc = json.loads((review / "regions.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise UserError(f"cannot read {review}/regions.json: {exc}") from None
    names = doc["classes"]
    h, w = doc["shape_hw"]
    labels = (mask_to_labels(read_image(base_mask)) if base_mask
              else np.zeros((h, w), np.uint8))
    changed = 0
    for r in doc["regions"]:
        region = np.unpackbits(np.load(review / f"{r['id']}.npy"))[: h * w].reshape(h, w) > 0
        label = r.get("corrected_label") or r["predicted_label"]
        if label not in names:
            raise UserError(f"region {r['id']}: unknown label {label!r} (use one of {names})")
        labels[region] = names.index(label)
        changed += bool(r.get("corrected_label")) and label != r["predicted_label"]
    if not cv2.imwrite(str(out), colour_mask(labels)):
        raise UserError(f"cannot write {out}")
    print(f"wrote {out}: {changed} regions relabelled")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("propose")
    p.add_argument("image", type=Path)
    p.add_argument("mask", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--min-area-px", type=int, default=50)
    a = sub.add_parser("apply")
    a.add_argument("review", type=Path)
    a.add_argument("--out", type=Path, required=True)
    a.add_argument("--base-mask", type=Path, help="the predicted mask (regions not listed kept)")
    args = ap.parse_args(argv)
    try:
        if args.cmd == "propose":
            return propose(args.image, args.mask, args.out, args.min_area_px)
        return apply(args.review, args.out, args.base_mask)
    except UserError as exc:
        print(f"aggregate_labels: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
