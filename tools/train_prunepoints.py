#!/usr/bin/env python3
"""Train the prune-point (leaf-centre heatmap) network with domain adaptation; export ONNX.

Source domain: crops of lone rendered rosette plants (borage, kale, chard, lettuces,
radicchio) with their leaf centres as Gaussian heatmaps. Target domain: crops of plants in
rendered gardens (occluded, mixed types), whose leaf labels are never used. A UNet (lite
ResNet encoder) predicts the heatmap; a domain classifier on the encoder's deepest features
is trained through a gradient-reversal layer so the features cannot tell the domains apart
(DANN, as the paper does from CVPPP to the garden).

With `--target-labels` the garden crops are trained on their leaf centres too: the twin
knows every visible leaf, which a real garden's photos would not (see the model card's
real-photo path); the domain classifier then still aligns lone plants with gardens.

    python tools/train_prunepoints.py --iterations 1500 --export models/prunepoints
"""

from __future__ import annotations

import argparse
import math
import pickle
import sys
import time
from pathlib import Path

import numpy as np

from tools.train_extra import require_torch

require_torch("train_prunepoints")

import torch
from torch.nn import functional as F

from edge.perception.prunepoints import CROP_RADII
from tools import card_text
from tools.checkpoints import resume
from tools.heldout import HeldOutSeedError, refuse_held_out
from tools.pp.data import (
    SOURCE_TYPES,
    garden_samples,
    garden_seeds,
    gaussian_heatmap,
    source_samples,
)
from tools.pp.net import HeatmapDANN, HeatmapExport
from tools.seg.export import write_card


def augment(img: np.ndarray, heat: np.ndarray | None, rng: np.random.Generator):
    k = int(rng.integers(4))
    img = np.rot90(img, k)
    heat = None if heat is None else np.rot90(heat, k)
    if rng.random() < 0.5:
        img = img[:, ::-1]
        heat = None if heat is None else heat[:, ::-1]
    gain = rng.uniform(0.8, 1.2)
    img = np.clip(img.astype(np.float32) * gain + rng.normal(0, 4, img.shape), 0, 255)
    return img, heat


def heatmap_loss(logits: torch.Tensor, pairs: list[tuple[np.ndarray, np.ndarray]]
                 ) -> torch.Tensor:
    """Squared error of the predicted heatmap, weighted 21x on the leaf-centre peaks."""
    truth = torch.from_numpy(np.stack([np.ascontiguousarray(h) for _, h in pairs]))[:, None]
    return ((torch.sigmoid(logits) - truth) ** 2 * (1 + 20 * truth)).mean()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--crop-px", type=int, default=96)
    ap.add_argument("--sigma-px", type=float, default=2.5)
    ap.add_argument("--source", type=int, default=600, help="lone-plant source crops")
    ap.add_argument("--cycles", type=int, default=4, help="rendered gardens for the target")
    ap.add_argument("--days", default="25,35,45,55")
    ap.add_argument("--iterations", type=int, default=1500)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--domain-weight", type=float, default=0.3)
    ap.add_argument("--target-labels", action="store_true",
                    help="train on the garden crops' visible leaf centres as well")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--run", type=Path, default=Path("runs/prunepoints"))
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--export", type=Path)
    ap.add_argument("--export-only", action="store_true",
                    help="export the run's last checkpoint without training further")
    args = ap.parse_args()
    try:
        training_seeds = refuse_held_out("train_prunepoints",
                                         garden_seeds(args.cycles, args.seed + 1))
    except HeldOutSeedError as e:
        ap.error(str(e))
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    args.run.mkdir(parents=True, exist_ok=True)
    data_path = args.run / "data.pkl"
    if data_path.exists():
        source, target = pickle.loads(data_path.read_bytes())
    else:
        print(f"rendering {args.source} source crops and {args.cycles} target gardens")
        source = source_samples(args.source, args.crop_px, rng)
        target = garden_samples(args.cycles, [int(d) for d in args.days.split(",")],
                                args.crop_px, args.seed + 1)
        data_path.write_bytes(pickle.dumps((source, target)))
    print(f"{len(source)} source crops, {len(target)} target crops"
          f" ({'labels used' if args.target_labels else 'labels unused'})")
    src_x = np.stack([s.crop.image_bgr[..., ::-1] for s in source])
    src_y = np.stack([gaussian_heatmap(s.leaf_px, args.crop_px, args.sigma_px) for s in source])
    tgt_x = np.stack([s.crop.image_bgr[..., ::-1] for s in target])
    tgt_y = (np.stack([gaussian_heatmap(s.leaf_px, args.crop_px, args.sigma_px)
                       for s in target]) if args.target_labels else None)
    allx = np.concatenate([src_x, tgt_x]).astype(np.float32) / 255
    mean, std = allx.reshape(-1, 3).mean(0), allx.reshape(-1, 3).std(0) + 1e-6
    del allx
    net = HeatmapDANN("lite")
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, args.lr, total_steps=args.iterations)
    start, ckpt_path = 0, args.run / "checkpoint.pt"
    if args.export_only:
        args.resume = True
        args.iterations = torch.load(ckpt_path, weights_only=False)["iteration"]
    if args.resume and ckpt_path.exists():
        start = resume(ckpt_path, net, opt, sched, rng)["iteration"]
    m_t, s_t = torch.tensor(mean).view(1, 3, 1, 1), torch.tensor(std).view(1, 3, 1, 1)

    def tensor(imgs: list[np.ndarray]) -> torch.Tensor:
        x = torch.from_numpy(np.stack(imgs).astype(np.float32) / 255).permute(0, 3, 1, 2)
        return (x - m_t) / s_t

    t0, avg = time.perf_counter(), None
    if args.export_only:
        avg = torch.load(ckpt_path, weights_only=False).get("losses")
    net.train()
    for it in range(start, args.iterations):
        p = it / args.iterations
        lam = 2 / (1 + math.exp(-10 * p)) - 1
        si = rng.integers(len(source), size=args.batch)
        ti = rng.integers(len(target), size=args.batch)
        s_pairs = [augment(src_x[i], src_y[i], rng) for i in si]
        t_pairs = [augment(tgt_x[i], None if tgt_y is None else tgt_y[i], rng) for i in ti]
        heat_s, dom_s = net(tensor([a for a, _ in s_pairs]), lam)
        heat_t, dom_t = net(tensor([a for a, _ in t_pairs]), lam)
        heat_loss = heatmap_loss(heat_s, s_pairs)
        if tgt_y is not None:
            heat_loss = 0.5 * (heat_loss + heatmap_loss(heat_t, t_pairs))
        dom_logits = torch.cat([dom_s, dom_t])[:, 0]
        dom_truth = torch.cat([torch.zeros(args.batch), torch.ones(args.batch)])
        dom_loss = F.binary_cross_entropy_with_logits(dom_logits, dom_truth)
        loss = heat_loss + args.domain_weight * dom_loss
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        avg = (heat_loss.item(), dom_loss.item()) if avg is None else (
            0.95 * avg[0] + 0.05 * heat_loss.item(), 0.95 * avg[1] + 0.05 * dom_loss.item())
        done = it + 1
        if done % 20 == 0 or done == args.iterations:
            rate = (done - start) / (time.perf_counter() - t0)
            bar = "#" * int(30 * done / args.iterations)
            print(f"\r[{bar:<30}] {done}/{args.iterations} heatmap {avg[0]:.4f} domain"
                  f" {avg[1]:.3f} {rate:.2f} it/s eta {(args.iterations - done) / rate / 60:4.1f}"
                  " min", end="", flush=True)
        if done % 200 == 0 or done == args.iterations:
            torch.save({"model": net.state_dict(), "optimizer": opt.state_dict(),
                        "scheduler": sched.state_dict(), "iteration": done,
                        "rng": rng.bit_generator.state, "losses": avg}, ckpt_path)
    print()
    if args.export:
        path = args.export.with_suffix(".onnx")
        path.parent.mkdir(parents=True, exist_ok=True)
        net.eval()
        torch.onnx.export(HeatmapExport(net), (torch.zeros(1, 3, args.crop_px, args.crop_px),),
                          str(path), dynamo=False, opset_version=17, input_names=["crop"],
                          output_names=["heatmap"], dynamic_axes={"crop": {0: "batch"},
                                                                  "heatmap": {0: "batch"}})
        write_card(path.with_suffix(".json"), {
            "name": path.stem,
            "task": "leaf-centre heatmap of one plant crop (prune-point identification)",
            **card_text.PRUNEPOINTS,
            "architecture": "UNet, lite ResNet encoder, with a domain classifier behind a"
                            " gradient-reversal layer during training (not exported)",
            "onnx": {"file": path.name, "opset": 17, "input": "crop", "output": "heatmap",
                     "input_layout": "NCHW float32 RGB, (x / 255 - mean) / std",
                     "output_layout": "N1HW float32 0..1"},
            "crop_px": args.crop_px, "crop_radii": CROP_RADII,
            "crop": "the plant's disk centre +- 1.5 radii, resized, outside the disk black",
            "normalisation": {"mean": [round(float(v), 6) for v in mean],
                              "std": [round(float(v), 6) for v in std]},
            "heatmap_sigma_px": args.sigma_px, "threshold": 0.3,
            "suppress_px": math.ceil(1.5 * args.sigma_px),
            "training": {
                "tool": "tools/train_prunepoints.py", "seed": args.seed,
                "garden_seeds": training_seeds,
                "iterations": args.iterations, "batch": args.batch, "lr": args.lr,
                "domain_weight": args.domain_weight, "target_labels": args.target_labels,
                "source": f"{len(source)} crops of lone rendered plants of"
                          f" {', '.join(SOURCE_TYPES)} with their leaf centres",
                "target": f"{len(target)} crops of plants in {args.cycles} rendered gardens"
                          f" (days {args.days}); their leaf labels are"
                          f" {'used' if args.target_labels else 'not used'}",
                "final_heatmap_loss": round(avg[0], 5) if avg else None,
            },
            "metrics": {},
        })
        print(f"exported {path} and its card")
    return 0


if __name__ == "__main__":
    sys.exit(main())
