#!/usr/bin/env python3
"""Benchmark segmentation of a full-bed overhead image (3478 x 1630 px, the paper's crop).

For each variant (ONNX fp32, ONNX int8, and the same network in PyTorch eager from the
training checkpoint) a fresh process loads the model, segments the image `--repeats`
times and reports the median seconds per image and its peak resident memory (whole
process, model and Python included).

    python tools/bench_segmentation.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PAPER_CROP_PX = (3478, 1630)
SCALE = (PAPER_CROP_PX[0] / 300.0, PAPER_CROP_PX[1] / 150.0)


def test_image() -> np.ndarray:
    """A rendered full bed (two halves of the paper's garden at day 40) at the crop's size."""
    import cv2

    from drivers.sim import GardenAppearance, render_overhead
    from edge.garden.sim import GardenSimulator
    from edge.garden.state import load_placement
    from edge.garden.types import load_parameter_set

    sim = GardenSimulator(load_placement("paper-20"), load_parameter_set("calibrated"), 0)
    sim.run(40)
    half = render_overhead(sim.state(), GardenAppearance(0), day=40, px_per_cm=11.6).image_bgr
    return cv2.resize(np.hstack([half, half[:, ::-1]]), PAPER_CROP_PX, interpolation=cv2.INTER_AREA)


def run_variant(variant: str, repeats: int) -> dict[str, float]:
    image = test_image()
    if variant in ("fp32", "int8", "fp32-flip-tta"):
        from edge.perception.segmentation import SegmentationModel

        path = ROOT / "models" / ("segmentation_int8.onnx" if variant == "int8"
                                  else "segmentation.onnx")
        model = SegmentationModel.load(path, flip_tta=variant == "fp32-flip-tta")

        def once() -> None:
            model.segment(image, SCALE)
    else:
        import torch

        from edge.perception.segmentation import SegmentationModel
        from tools.seg.unet import UNet

        card_model = SegmentationModel.load(ROOT / "models" / "segmentation.onnx")
        ckpt = torch.load(ROOT / "runs" / "segmentation_s6" / "checkpoint.pt",
                          weights_only=False)
        net = UNet(card_model.n_classes, ckpt["encoder"])
        net.load_state_dict(ckpt["model"])
        net.eval()
        torch.set_num_threads(2)

        class Eager:
            def run(self, names, feeds):
                with torch.inference_mode():
                    x = torch.from_numpy(next(iter(feeds.values())))
                    return [torch.softmax(net(x), 1).numpy()]

        card_model.session = Eager()

        def once() -> None:
            card_model.segment(image, SCALE)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        once()
        times.append(time.perf_counter() - t0)
    return {"s_per_image": statistics.median(times),
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--variant", help=argparse.SUPPRESS)
    ap.add_argument("--update-card", action="store_true",
                    help="write the figures into models/segmentation*.json")
    args = ap.parse_args()
    if args.variant:
        print(json.dumps(run_variant(args.variant, args.repeats)))
        return 0
    print(f"full bed {PAPER_CROP_PX[0]} x {PAPER_CROP_PX[1]} px at"
          f" {SCALE[0]:.2f} x {SCALE[1]:.2f} px/cm, median of {args.repeats}")
    results = {}
    for variant in ("fp32", "int8", "fp32-flip-tta", "torch-eager"):
        proc = subprocess.run([sys.executable, __file__, "--variant", variant,
                               "--repeats", str(args.repeats)], capture_output=True, text=True)
        if proc.returncode != 0:
            print(f"{variant:>12}: failed: {proc.stderr.strip().splitlines()[-1:]}")
            continue
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        results[variant] = r
        print(f"{variant:>12}: {r['s_per_image']:.3f} s per image,"
              f" peak RSS {r['peak_rss_mib']:.0f} MiB")
    if "fp32" in results and "int8" in results:
        speedup = results["fp32"]["s_per_image"] / results["int8"]["s_per_image"]
        print(f"int8 speed-up over fp32: {speedup:.2f}x")
    if args.update_card:
        for name in ("segmentation", "segmentation_int8"):
            card_path = ROOT / "models" / f"{name}.json"
            card = json.loads(card_path.read_text())
            card.setdefault("metrics", {})["benchmark"] = {
                "protocol": "tools/bench_segmentation.py: full bed 3478 x 1630 px, median of"
                            f" {args.repeats}, 2-core x86-64 CI machine, peak RSS of the whole"
                            " process (simulator and renderer for the test image included)",
                **{k: {m: round(v, 3) for m, v in r.items()} for k, r in results.items()},
            }
            card_path.write_text(json.dumps(card, indent=2) + "\n")
        print("updated the model cards")
    return 0


if __name__ == "__main__":
    sys.exit(main())
