#!/usr/bin/env python3
"""Benchmark segmentation of a full-bed overhead image (3478 x 1630 px, the paper's crop).

Speed: one process loads the ONNX variants (fp32, int8, fp32 with flip TTA) and segments
the image with each in turn, `--repeats` rounds interleaved (so the machine's load falls on
all alike), and prints the median and the best seconds per image and the int8 speed-up.
Memory (`--memory`): for each variant (and the same network in PyTorch eager, which needs
the `train` extra: the shipped ONNX model's weights loaded back into the network, or a
training checkpoint with `--checkpoint`) a fresh process loads
the model, segments the image and reports its peak resident memory (whole process, model
and Python included) and its seconds per image. Operators (`--ops`): onnxruntime's own
profile of the fp32 and int8 networks on a batch of four tiles, milliseconds per operator
type, to show where the int8 graph's time goes.

    python tools/bench_segmentation.py [--repeats 5] [--memory] [--ops] [--checkpoint PATH]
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


ONNX_VARIANTS = ("fp32", "int8", "fp32-flip-tta")


def onnx_path(variant: str) -> Path:
    """The shipped ONNX file a variant runs."""
    return ROOT / "models" / ("segmentation_int8.onnx" if variant == "int8"
                              else "segmentation.onnx")


def onnx_model(variant: str):
    from edge.perception.segmentation import SegmentationModel

    return SegmentationModel.load(onnx_path(variant), flip_tta=variant == "fp32-flip-tta")


class _TimedSession:
    """An onnxruntime session that adds up the seconds spent in `run`."""

    def __init__(self, session) -> None:
        self.session, self.seconds = session, 0.0

    def run(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self.session.run(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t0


def interleaved(repeats: int) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Seconds per image of each ONNX variant, the variants taking turns in one process,
    and of those the seconds spent in onnxruntime (the network alone)."""
    image = test_image()
    models = {v: onnx_model(v) for v in ONNX_VARIANTS}
    for model in models.values():  # warm each session on the full image once
        model.segment(image, SCALE)
        model.session = _TimedSession(model.session)
    times: dict[str, list[float]] = {v: [] for v in ONNX_VARIANTS}
    network: dict[str, list[float]] = {v: [] for v in ONNX_VARIANTS}
    for _ in range(repeats):
        for variant, model in models.items():
            model.session.seconds = 0.0
            t0 = time.perf_counter()
            model.segment(image, SCALE)
            times[variant].append(time.perf_counter() - t0)
            network[variant].append(model.session.seconds)
    return times, network


def op_profile(repeats: int) -> dict[str, dict[str, float]]:
    """Milliseconds per batch of four tiles that onnxruntime spends in each operator type
    (its optimised graph), for the fp32 and the int8 network."""
    import tempfile

    import onnxruntime as ort

    from edge.perception.model_card import SegmentationCard, load_card

    out: dict[str, dict[str, float]] = {}
    for variant in ("fp32", "int8"):
        path = onnx_path(variant)
        card = load_card(path.with_suffix(".json"), SegmentationCard)
        tile = card.tile_px
        batch = np.random.default_rng(0).standard_normal((4, 3, tile, tile)).astype(np.float32)
        opts = ort.SessionOptions()
        opts.enable_profiling, opts.log_severity_level = True, 3
        opts.profile_file_prefix = str(Path(tempfile.gettempdir()) / "bench_seg")
        session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        feeds = {card.onnx.input: batch}
        for _ in range(repeats + 2):
            session.run(None, feeds)
        profile = Path(session.end_profiling())
        per_op: dict[str, float] = {}
        runs = 0
        for event in json.loads(profile.read_text()):
            if event.get("cat") == "Node" and event["name"].endswith("_kernel_time"):
                op = event["args"]["op_name"]
                per_op[op] = per_op.get(op, 0.0) + event["dur"] / 1000
            elif event.get("name") == "model_run":
                runs += 1
        profile.unlink()
        out[variant] = {op: ms / max(runs, 1) for op, ms in
                        sorted(per_op.items(), key=lambda kv: -kv[1])}
    return out


def run_variant(variant: str, repeats: int, checkpoint: Path | None) -> dict[str, float]:
    image = test_image()
    if variant in ONNX_VARIANTS:
        model = onnx_model(variant)

        def once() -> None:
            model.segment(image, SCALE)
    else:
        import torch

        from edge.perception.segmentation import LOGITS, SegmentationModel
        from tools.seg.unet import UNet

        onnx_path = ROOT / "models" / "segmentation.onnx"
        card_model = SegmentationModel.load(onnx_path)
        if checkpoint is None:
            from tools.seg.from_onnx import unet_from_onnx

            net = unet_from_onnx(onnx_path, card_model.n_classes, torch.zeros(1, 3, 64, 64))
        elif not checkpoint.is_file():
            raise SystemExit(f"no training checkpoint at {checkpoint}")
        else:
            ckpt = torch.load(checkpoint, weights_only=False)
            net = UNet(card_model.n_classes, ckpt["encoder"])
            net.load_state_dict(ckpt["model"])
        net.eval()
        torch.set_num_threads(2)

        logits = card_model.card.onnx.output_layout == LOGITS

        class Eager:  # gives what the card's graph gives
            def run(self, names, feeds):
                with torch.inference_mode():
                    y = net(torch.from_numpy(next(iter(feeds.values()))))
                    return [(y if logits else torch.softmax(y, 1)).numpy()]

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
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--memory", action="store_true",
                    help="also each variant in a fresh process: peak RSS and s per image")
    ap.add_argument("--checkpoint", type=Path, default=None,
                    help="training checkpoint for the PyTorch eager row of --memory (default:"
                         " the shipped ONNX model's weights)")
    ap.add_argument("--ops", action="store_true",
                    help="also onnxruntime's profile of each network per operator type")
    ap.add_argument("--variant", help=argparse.SUPPRESS)
    ap.add_argument("--update-card", action="store_true",
                    help="write the figures into models/segmentation*.json")
    args = ap.parse_args()
    if args.variant:
        print(json.dumps(run_variant(args.variant, args.repeats, args.checkpoint)))
        return 0
    # the fresh processes first: a child's peak RSS counts the pages it was forked with
    fresh: dict[str, dict[str, float]] = {}
    if args.memory:
        print("each variant in a fresh process:")
        for variant in (*ONNX_VARIANTS, "torch-eager"):
            extra = ["--checkpoint", str(args.checkpoint)] if args.checkpoint else []
            proc = subprocess.run([sys.executable, __file__, "--variant", variant, "--repeats",
                                   str(args.repeats), *extra],
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                why = (proc.stderr.strip().splitlines() or ["failed"])[-1]
                print(f"{variant:>14}: not run: {why}")
                continue
            r = json.loads(proc.stdout.strip().splitlines()[-1])
            fresh[variant] = {"fresh_process_s_per_image": r["s_per_image"],
                              "peak_rss_mib": r["peak_rss_mib"]}
            print(f"{variant:>14}: {r['s_per_image']:.3f} s per image,"
                  f" peak RSS {r['peak_rss_mib']:.0f} MiB")
    print(f"full bed {PAPER_CROP_PX[0]} x {PAPER_CROP_PX[1]} px at"
          f" {SCALE[0]:.2f} x {SCALE[1]:.2f} px/cm, {args.repeats} rounds interleaved in one"
          " process")
    times, network = interleaved(args.repeats)
    results: dict[str, dict[str, float]] = {}
    for variant, ts in times.items():
        results[variant] = {"s_per_image": statistics.median(ts), "best_s": min(ts),
                            "network_s": statistics.median(network[variant]),
                            **fresh.get(variant, {})}
        print(f"{variant:>14}: median {statistics.median(ts):.3f} s per image,"
              f" best {min(ts):.3f} s; in onnxruntime {statistics.median(network[variant]):.3f} s")
    speedup = results["fp32"]["s_per_image"] / results["int8"]["s_per_image"]
    best = results["fp32"]["best_s"] / results["int8"]["best_s"]
    net = results["fp32"]["network_s"] / results["int8"]["network_s"]
    print(f"int8 speed-up over fp32: {speedup:.2f}x (median), {best:.2f}x (best); the network"
          f" alone {net:.2f}x (the rest, resizing, tiling, softmax and argmax, is shared)")
    print(f"peak RSS of this process (all three loaded): "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    if args.ops:
        profile = op_profile(args.repeats)
        print("onnxruntime's profile, ms per batch of four tiles by operator type:")
        for variant, per_op in profile.items():
            total = sum(per_op.values())
            top = ", ".join(f"{op} {ms:.2f}" for op, ms in list(per_op.items())[:6])
            print(f"{variant:>14}: {total:.2f} ms: {top}")
        conv32 = profile["fp32"].get("Conv", 0.0)
        conv8 = profile["int8"].get("QLinearConv", 0.0)
        if conv8:
            rest = sum(profile["int8"].values()) - conv8
            print(f"convolutions: fp32 {conv32:.2f} ms, int8 {conv8:.2f} ms"
                  f" ({conv32 / conv8:.2f}x); the int8 graph's other operators {rest:.2f} ms")
    for variant in fresh.keys() - results.keys():
        results[variant] = fresh[variant]
    if args.update_card:
        for name in ("segmentation", "segmentation_int8"):
            card_path = ROOT / "models" / f"{name}.json"
            card = json.loads(card_path.read_text())
            card.setdefault("metrics", {})["benchmark"] = {
                "protocol": "tools/bench_segmentation.py: full bed 3478 x 1630 px, median and"
                            f" best of {args.repeats} rounds with the variants interleaved in"
                            " one process, 2-core x86-64 CI machine; peak RSS (with --memory)"
                            " of a fresh process per variant (simulator and renderer for the"
                            " test image included)",
                **{k: {m: round(v, 3) for m, v in r.items()} for k, r in results.items()},
            }
            card_path.write_text(json.dumps(card, indent=2) + "\n")
        print("updated the model cards")
    return 0


if __name__ == "__main__":
    sys.exit(main())
