"""`polyprune segment`: label an overhead image with the segmentation model."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from edge.errors import UserError
from edge.garden.state import GardenState
from edge.garden.types import load_parameter_set, plant_catalog
from edge.perception.prior import LocationPrior
from edge.perception.segmentation import DEFAULT_MODEL, SegmentationModel


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("segment", help="label an overhead image by plant type")
    p.add_argument("image", type=Path, help="overhead camera image (PNG, JPEG, ...)")
    p.add_argument("--out", type=Path, required=True, help="mask PNG in the label colours")
    p.add_argument("--prior", type=Path,
                   help="previous day's garden state JSON, or what `polyprune track --out`"
                        " writes (the last day's, or --prior-day's): location prior")
    p.add_argument("--prior-day", type=int,
                   help="with a `track --out` file: the day whose state is the prior")
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="ONNX model (card beside)")
    p.add_argument("--px-per-cm", type=float, nargs="+",
                   help="image scale: one value, or x and y (default: the image spans"
                        " --bed-cm, as a capture of a bed half does)")
    p.add_argument("--bed-cm", type=float, nargs=2, default=[150.0, 150.0],
                   metavar=("WIDTH", "HEIGHT"),
                   help="what the image spans when --px-per-cm is not given (default 150 150:"
                        " one bed half)")
    p.add_argument("--params", default="calibrated", help="simulator parameters for the prior")
    p.add_argument("--flip-tta", action="store_true",
                   help="also segment the mirror image and average (twice the time)")
    p.set_defaults(func=run_segment)


LOSSLESS_MASK_SUFFIXES = (".png", ".bmp", ".tif", ".tiff")


def read_image(path: Path) -> np.ndarray:
    """A BGR image from a file, with a clear error when it is missing or not an image."""
    if not path.is_file():
        raise UserError(f"image {path} does not exist")
    data = np.fromfile(str(path), np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if image is None:
        raise UserError(f"image {path} is corrupt or not in a format OpenCV reads")
    return image


def colour_mask(labels: np.ndarray) -> np.ndarray:
    """Label ids to a BGR image in the paper's label colours."""
    cat = plant_catalog()
    lut = np.array([cat.background_rgb, *[t.label_rgb for t in cat.types]], np.uint8)
    return lut[labels][..., ::-1]


def run_segment(args: argparse.Namespace) -> int:
    if args.out is not None and args.out.suffix.lower() not in LOSSLESS_MASK_SUFFIXES:
        raise UserError(f"--out {args.out}: a mask must be lossless"
                        f" ({', '.join(LOSSLESS_MASK_SUFFIXES)}): a lossy format blends the"
                        " label colours into colours no label has")
    image = read_image(args.image)
    if args.px_per_cm is None:
        if min(args.bed_cm) <= 0:
            raise UserError("--bed-cm takes two positive sizes in cm")
        scale: float | tuple[float, ...] = (image.shape[1] / args.bed_cm[0],
                                            image.shape[0] / args.bed_cm[1])
    elif len(args.px_per_cm) not in (1, 2) or min(args.px_per_cm) <= 0:
        raise UserError("--px-per-cm takes one or two positive numbers")
    else:
        scale = tuple(args.px_per_cm) if len(args.px_per_cm) == 2 else args.px_per_cm[0]
    prior = None
    if args.prior:
        state = _prior_state(args.prior, args.prior_day)
        prior = LocationPrior.from_state(state, load_parameter_set(args.params))
    model = SegmentationModel.load(args.model, flip_tta=args.flip_tta)
    seg = model.segment(image, scale, prior)
    mask = colour_mask(seg.labels_at(image.shape[:2]))
    if not cv2.imwrite(str(args.out), mask):
        raise UserError(f"cannot write {args.out}")
    shares = np.bincount(seg.labels.ravel(), minlength=len(plant_catalog().types) + 1)
    cov = 1 - shares[0] / seg.labels.size
    sx, sy = (scale, scale) if isinstance(scale, float) else scale
    print(f"wrote {args.out}: canopy {cov:.1%} of the image at {sx:.2f} x {sy:.2f} px/cm,"
          f" model {model.path.name}{' with the location prior' if prior else ''}")
    return 0


def _prior_state(path: Path, day: int | None) -> GardenState:
    """The prior's garden state: a state JSON, or a day of a `polyprune track --out` list."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise UserError(f"cannot read garden state {path}: {exc}") from None
    if isinstance(doc, list):
        days = [d for d in doc if isinstance(d, dict) and (day is None or d.get("day") == day)]
        if not days:
            raise UserError(f"{path} holds no tracked state"
                            f"{'' if day is None else f' of day {day}'}")
        doc = days[-1]
    elif day is not None and isinstance(doc, dict) and doc.get("day") != day:
        raise UserError(f"{path} is the state of day {doc.get('day')}, not of day {day}")
    return GardenState.from_dict(doc, str(path))
