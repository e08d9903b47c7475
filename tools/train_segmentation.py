#!/usr/bin/env python3
"""Train the plant-phenotyping segmentation network on rendered gardens and export ONNX.

A UNet with a ResNet encoder (`--encoder resnet34` as in the paper, `resnet18`, or `lite`
for the Pi) is trained on patches of twin-camera images of random protocol gardens (shift,
rotation, colour jitter, leaf overlays), with a class-weighted cross-entropy. Checkpoints
go to the run folder every `--checkpoint-every` iterations; `--resume` continues a run.
At the end the network is exported to one ONNX file (opset 17) with a model card beside it,
and optionally a static int8 copy.

    python tools/train_segmentation.py --iterations 3000 --export models/segmentation
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from tools.train_extra import require_torch

require_torch("train_segmentation")

import torch
from torch.nn import functional as F

from edge.garden.types import plant_catalog
from edge.perception.model_card import ModelError, SegmentationCard, load_card
from tools import card_text
from tools.checkpoints import resume
from tools.heldout import HeldOutSeedError, refuse_held_out
from tools.seg.data import (
    CAMERA_PX_PER_CM,
    PHOTO_CYCLE_PREFIX,
    PatchSampler,
    build_dataset,
    garden_seeds,
    load_samples,
    sample_garden_seeds,
    save_samples,
)
from tools.seg.export import (
    OUTPUT_LAYOUT,
    OUTPUT_NAME,
    export_onnx,
    quantize_int8,
    write_card,
)
from tools.seg.from_onnx import freeze_batchnorm, load_fused_onnx
from tools.seg.unet import ENCODERS, UNet


def parse_days(text: str) -> list[int]:
    start, stop, step = (int(v) for v in text.split(":"))
    return list(range(start, stop + 1, step))


def card_lineage(training: dict) -> tuple[list[int], list[str]]:
    """What the weights of a model card's `training` section learnt from: the garden seeds
    of all its stages, its own included, and their commands."""
    return ([*training.get("lineage_garden_seeds", []), *training.get("garden_seeds", [])],
            list(training.get("history", [])))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--encoder", choices=sorted(ENCODERS), default="lite")
    ap.add_argument("--px-per-cm", type=float, default=2.9, help="model scale")
    ap.add_argument("--cycles", type=int, default=10, help="rendered training cycles")
    ap.add_argument("--days", default="6:60:3", help="start:stop:step of rendered days")
    ap.add_argument("--iterations", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=12)
    ap.add_argument("--patch", type=int, default=160, help="patch size in px")
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--class-weight-power", type=float, default=0.5,
                    help="class weights are frequency ** -power")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--run", type=Path, default=Path("runs/segmentation"))
    ap.add_argument("--extra-data", type=Path, nargs="*", default=[],
                    help="train_data.npz files of other runs to train on as well")
    ap.add_argument("--checkpoint-every", type=int, default=200)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--init-from", type=Path,
                    help="start from this checkpoint's weights with a fresh schedule (fine-tune);"
                         " an exported .onnx model (its card beside it) also serves, its batch"
                         " norms then train on their stored statistics")
    ap.add_argument("--export", type=Path, help="ONNX path stem, e.g. models/segmentation")
    ap.add_argument("--int8", action="store_true", help="also write a static int8 model")
    ap.add_argument("--lineage-from", type=Path, default=None,
                    help="model card whose training gardens and history come before those an"
                         " --init-from checkpoint records (for checkpoints that predate the"
                         " records: the card of the model exported from them)")
    ap.add_argument("--export-only", action="store_true",
                    help="export the --init-from checkpoint as it is, without training")
    args = ap.parse_args()
    try:  # before any rendering: the gardens this run would render
        refuse_held_out("train_segmentation", garden_seeds(args.cycles, args.seed))
    except HeldOutSeedError as e:
        ap.error(str(e))

    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    args.run.mkdir(parents=True, exist_ok=True)
    data_path = args.run / "train_data.npz"
    days = parse_days(args.days)
    if data_path.exists():
        samples = load_samples(data_path)
        print(f"loaded {len(samples)} training images from {data_path}")
    else:
        print(f"rendering {args.cycles} cycles x {len(days)} days at {args.px_per_cm} px/cm")
        samples = build_dataset(args.cycles, days, args.px_per_cm, seed=args.seed)
        save_samples(samples, data_path)
    for extra in args.extra_data:
        more = load_samples(extra)
        samples = [*samples, *more]
        print(f"added {len(more)} training images from {extra}")
    photos = [smp for smp in samples if smp.cycle.startswith(PHOTO_CYCLE_PREFIX)]
    rendered = [smp for smp in samples if not smp.cycle.startswith(PHOTO_CYCLE_PREFIX)]
    try:  # what is trained on: a cached or extra data file may hold other gardens
        training_seeds = refuse_held_out("train_segmentation", sample_garden_seeds(samples))
    except HeldOutSeedError as e:
        ap.error(str(e))
    names = plant_catalog().names
    n_classes = len(names) + 1
    images = np.stack([s.image_rgb for s in samples]).astype(np.float32) / 255
    mean = images.reshape(-1, 3).mean(0)
    std = images.reshape(-1, 3).std(0) + 1e-6
    del images
    counts = np.bincount(np.concatenate([s.labels.ravel() for s in samples]),
                         minlength=n_classes).astype(np.float64)
    weights = np.maximum(counts / counts.sum(), 1e-4) ** -args.class_weight_power
    weights = weights / weights.mean()

    net = UNet(n_classes, args.encoder)
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-4)
    if args.export_only and not args.init_from:
        ap.error("--export-only needs --init-from CHECKPOINT")
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=args.lr,
                                                total_steps=max(args.iterations, 1),
                                                pct_start=0.1)
    start = 0
    ckpt_path = args.run / "checkpoint.pt"
    rng = np.random.default_rng(args.seed)
    init_note = None
    frozen_bn = False
    # what the weights learnt before this run: the garden seeds of every earlier stage and
    # the command of each, carried from the ONNX model's card or the checkpoint into the card
    lineage_seeds: list[int] = []
    history: list[str] = []
    command = "python tools/train_segmentation.py " + " ".join(sys.argv[1:])
    if args.init_from and args.init_from.suffix == ".onnx":
        if args.export_only:
            ap.error("--export-only needs a torch checkpoint, not an ONNX model")
        try:
            init_card = load_card(args.init_from.with_suffix(".json"), SegmentationCard)
            load_fused_onnx(net, args.init_from, torch.zeros(1, 3, args.patch, args.patch))
        except (ModelError, ValueError) as e:
            ap.error(f"--init-from {args.init_from}: {e}")
        mean = np.asarray(init_card.normalisation.mean, np.float32)
        std = np.asarray(init_card.normalisation.std, np.float32)
        frozen_bn = True
        trained = (init_card.model_extra or {}).get("training", {})
        lineage_seeds, history = card_lineage(trained)
        init_note = (f"fine-tuned from {args.init_from.name}"
                     f" ({trained.get('init') or 'trained by this tool'};"
                     f" {trained.get('iterations')} iterations at the last stage)")
        print(f"initialised from {args.init_from}: {init_note}")
    elif args.init_from:
        init = torch.load(args.init_from, weights_only=False)
        net.load_state_dict(init["model"])
        if "lineage_garden_seeds" not in init and args.lineage_from is None:
            ap.error(f"--init-from {args.init_from}: the checkpoint does not record the gardens"
                     " its weights learnt from before its own run (it predates the records);"
                     " give --lineage-from with the card of a model exported from it")
        if "mean" in init and "std" in init:  # keep the normalisation the weights learnt
            mean = np.asarray(init["mean"], np.float32)
            std = np.asarray(init["std"], np.float32)
        frozen_bn = bool(init.get("frozen_bn", False))
        lineage_seeds = list(init.get("lineage_garden_seeds", []))
        history = list(init.get("history", []))
        init_note = (f"fine-tuned from a checkpoint of {init['iteration']} iterations"
                     f" ({init.get('note') or 'this tool, same data'})")
        if args.export_only:  # the checkpoint is this stage: its ancestors stay as they are
            init_note, loss_at_init = init.get("note"), init.get("loss")
            args.iterations = start_at = int(init["iteration"])
            command = init.get("command", command)
        else:  # the checkpoint's own run is an earlier stage now
            lineage_seeds += init.get("garden_seeds", [])
            history += [init["command"]] if "command" in init else []
        print(f"initialised from {args.init_from}: {init_note}")
    if args.lineage_from is not None:
        if not args.init_from or args.init_from.suffix == ".onnx":
            ap.error("--lineage-from completes a torch checkpoint's --init-from")
        try:
            ancestors = (load_card(args.lineage_from, SegmentationCard).model_extra or {}
                         ).get("training", {})
        except ModelError as e:
            ap.error(f"--lineage-from: {e}")
        if "garden_seeds" not in ancestors:
            ap.error(f"--lineage-from {args.lineage_from}: the card names no training gardens")
        earlier_seeds, earlier_history = card_lineage(ancestors)
        lineage_seeds, history = [*earlier_seeds, *lineage_seeds], [*earlier_history, *history]
    if args.resume and ckpt_path.exists():
        checkpoint = resume(ckpt_path, net, opt, sched, rng)
        start, frozen_bn = checkpoint["iteration"], bool(checkpoint.get("frozen_bn", False))
        lineage_seeds = list(checkpoint.get("lineage_garden_seeds", lineage_seeds))
        history = list(checkpoint.get("history", history))
        print(f"resumed {ckpt_path} at iteration {start}")
    try:
        lineage_seeds = refuse_held_out("train_segmentation", lineage_seeds)
    except HeldOutSeedError as e:
        ap.error(f"--init-from {args.init_from}: the weights learnt from held-out gardens: {e}")
    sampler = PatchSampler(samples, args.patch, rng)
    w_t = torch.tensor(weights, dtype=torch.float32)
    mean_t = torch.tensor(mean).view(1, 3, 1, 1)
    std_t = torch.tensor(std).view(1, 3, 1, 1)

    def save(iteration: int) -> None:
        torch.save({"model": net.state_dict(), "optimizer": opt.state_dict(),
                    "scheduler": sched.state_dict(), "iteration": iteration,
                    "rng": rng.bit_generator.state, "encoder": args.encoder, "note": init_note,
                    "frozen_bn": frozen_bn, "garden_seeds": training_seeds,
                    "lineage_garden_seeds": lineage_seeds, "history": history,
                    "command": command,
                    "loss": loss_avg,
                    "mean": mean.tolist(), "std": std.tolist()}, ckpt_path)

    net.train()
    if frozen_bn:
        freeze_batchnorm(net)
    t0, loss_avg = time.perf_counter(), None
    if args.export_only:
        start, loss_avg = start_at, loss_at_init
    for it in range(start, args.iterations):
        x, y = sampler.batch(args.batch)
        xt = (torch.from_numpy(x).permute(0, 3, 1, 2).float() / 255 - mean_t) / std_t
        yt = torch.from_numpy(y.astype(np.int64))
        loss = F.cross_entropy(net(xt), yt, weight=w_t)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        loss_avg = loss.item() if loss_avg is None else 0.95 * loss_avg + 0.05 * loss.item()
        done = it + 1
        if done % 20 == 0 or done == args.iterations:
            rate = (done - start) / (time.perf_counter() - t0)
            eta = (args.iterations - done) / max(rate, 1e-9)
            bar = "#" * int(30 * done / args.iterations)
            print(f"\r[{bar:<30}] {done}/{args.iterations} loss {loss_avg:.4f}"
                  f" {rate:.2f} it/s eta {eta / 60:4.1f} min", end="", flush=True)
        if done % args.checkpoint_every == 0 or done == args.iterations:
            save(done)
    if not args.export_only:
        print()
    if args.export:
        net.eval()
        onnx_path = args.export.with_suffix(".onnx")
        onnx_path.parent.mkdir(parents=True, exist_ok=True)
        side_multiple_px = export_onnx(net, onnx_path, 256)
        catalog = plant_catalog()
        card = {
            "name": onnx_path.stem,
            "task": "semantic segmentation of an overhead garden image into plant types",
            **card_text.SEGMENTATION,
            "architecture": f"UNet, ResNet encoder '{args.encoder}'"
                            f" ({sum(p.numel() for p in net.parameters())} parameters)",
            "onnx": {"file": onnx_path.name, "opset": 17, "input": "image",
                     "input_layout": "NCHW float32 RGB, (x / 255 - mean) / std",
                     "output": OUTPUT_NAME, "output_layout": OUTPUT_LAYOUT,
                     "side_multiple_px": side_multiple_px},
            "classes": ["background", *catalog.names],
            "colours_rgb": [list(catalog.background_rgb), *[list(t.label_rgb)
                                                           for t in catalog.types]],
            "normalisation": {"mean": [round(float(v), 6) for v in mean],
                              "std": [round(float(v), 6) for v in std]},
            "px_per_cm": args.px_per_cm,
            "camera_px_per_cm": CAMERA_PX_PER_CM,
            "tile_px": 256,
            "tile_overlap_px": 32,
            "training": {
                "tool": "tools/train_segmentation.py",
                "data": f"{len(rendered)} twin-camera images of"
                        f" {len({smp.cycle for smp in rendered})} random protocol"
                        f" gardens (two of each type, half of them pruned), days {args.days},"
                        " rendered at 11.6 px/cm by drivers/sim and reduced to model scale"
                        + (f"; {len(photos)} tiles of real photos of"
                           f" {len({smp.cycle for smp in photos})} gardens, masks corrected"
                           " with tools/aggregate_labels.py (tools/photo_dataset.py)"
                           if photos else ""),
                "seed": args.seed, "garden_seeds": training_seeds,
                "lineage_garden_seeds": lineage_seeds,
                "history": [*history, command],
                "iterations": args.iterations, "batch": args.batch,
                "patch_px": args.patch, "lr": args.lr,
                "augmentation": "shift, rotation, scale 0.8-1.25, flip, colour jitter, noise,"
                                " leaf overlays",
                "loss": "class-weighted cross-entropy (frequency ** -"
                        f"{args.class_weight_power:g})",
                "final_loss": None if loss_avg is None else round(float(loss_avg), 5),
                **({"init": init_note} if init_note else {}),
            },
            "metrics": {},
        }
        write_card(onnx_path.with_suffix(".json"), card)
        print(f"exported {onnx_path} and its card")
        if args.int8:
            tiles = []
            for s in samples[:: max(1, len(samples) // 16)]:
                img = (s.image_rgb[:256, :256].astype(np.float32) / 255 - mean) / std
                tiles.append(img.transpose(2, 0, 1))
            int8_path = onnx_path.with_name(onnx_path.stem + "_int8.onnx")
            quantize_int8(onnx_path, int8_path, tiles)
            card8 = {**card, "name": int8_path.stem,
                     "onnx": {**card["onnx"], "file": int8_path.name},  # type: ignore[dict-item]
                     "quantisation": "static QDQ, uint8 activations, per-channel int8 weights,"
                                     f" calibrated on {len(tiles)} training tiles"}
            write_card(int8_path.with_suffix(".json"), card8)
            print(f"exported {int8_path} and its card")
    return 0


if __name__ == "__main__":
    sys.exit(main())
