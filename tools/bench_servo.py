#!/usr/bin/env python3
"""Visual servoing on the twin: success rate, iterations and time per localisation, on the
held-out gardens (tools/heldout.py).

Each trial takes a held-out garden on a day (30..60, calibrated simulator), a prune target on
a random plant, an on-board camera at one of several heights, and a gantry whose position is
off by an unknown bias (up to `--bias-cm` on each axis, as a mapping from overhead pixels to
gantry coordinates that ignores plant height would be). The servo loop commands the gantry;
the twin renders what the on-board camera sees from its own pose (drivers.sim.onboard: the
leaves drawn again in perspective at their heights, its own light and shadows, exposure,
blur, sensor noise and a small pose error; `--view warp`: the old warp of the overhead
frame), and the loop localises it in the overhead image of that morning. A trial succeeds
when the loop reports convergence and the tool truly is within 1 cm of the target.

Prints the success rate over all trials and per garden (mean and worst garden).

    python tools/bench_servo.py [--gardens 10] [--trials-per-garden 24] [--view scene|warp]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import statistics
import sys
import time

import numpy as np

from drivers.sim import PX_PER_CM, GardenAppearance, OnboardCamera, render_onboard, render_overhead
from drivers.sim.onboard import CaptureConditions, render_onboard_view
from edge.garden.sim import GardenSimulator
from edge.garden.types import load_parameter_set
from edge.perception.servo import Localiser, LocaliserConfig, OnboardCameraModel, servo_to
from tools.heldout import held_out_gardens


async def trial(capture_at, localiser: Localiser, target, bias, times):
    """One servo run; returns the result and the tool's true distance to the target (cm)."""
    actual = {"pos": (0.0, 0.0), "captures": 0}

    async def move(cmd):
        actual["pos"] = (cmd[0] + bias[0], cmd[1] + bias[1])

    async def capture():
        actual["captures"] += 1
        return capture_at(actual["pos"], actual["captures"])

    def locate(image, expected):
        t0 = time.perf_counter()
        try:
            return localiser.localise(image, expected)
        finally:
            times.append(time.perf_counter() - t0)

    result = await servo_to(target, target, move, capture, locate)
    return result, math.dist(actual["pos"], target)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--gardens", type=int, default=10, help="held-out gardens (default 10)")
    ap.add_argument("--trials-per-garden", type=int, default=24)
    ap.add_argument("--days", default="30,40,50,60")
    ap.add_argument("--heights-cm", default="55,70,85", help="on-board camera heights")
    ap.add_argument("--bias-cm", type=float, default=6.0)
    ap.add_argument("--view", choices=("scene", "warp"), default="scene")
    ap.add_argument("--keep-fraction", type=float, default=LocaliserConfig.keep_fraction)
    ap.add_argument("--fine-factor", type=float, default=LocaliserConfig.fine_factor)
    ap.add_argument("--fine-keep-fraction", type=float,
                    default=LocaliserConfig.fine_keep_fraction)
    ap.add_argument("--min-score", type=float, default=LocaliserConfig.min_score)
    ap.add_argument("--feature", default=LocaliserConfig.feature,
                    choices=("gray", "chroma", "highpass", "chroma+highpass"))
    args = ap.parse_args()
    days = [int(d) for d in args.days.split(",")]
    heights = [float(h) for h in args.heights_cm.split(",")]
    params = load_parameter_set("calibrated")
    config = LocaliserConfig(keep_fraction=args.keep_fraction, fine_factor=args.fine_factor,
                             feature=args.feature, min_score=args.min_score,
                             fine_keep_fraction=args.fine_keep_fraction)
    per_garden: dict[str, float] = {}
    iters, times, truths, n_ok, n = [], [], [], 0, 0
    for garden in held_out_gardens(args.gardens):
        rng = np.random.default_rng([garden.seed, 0x5E7F0])
        sim = GardenSimulator(garden.placement, params, garden.seed)
        appearance = GardenAppearance(garden.seed)
        ok = count = 0
        for day in range(1, max(days) + 1):
            sim.step()
            if day not in days:
                continue
            state = sim.state()
            frame = render_overhead(state, appearance, px_per_cm=PX_PER_CM)
            for k in range(max(1, args.trials_per_garden // len(days))):
                h = heights[k % len(heights)]
                camera = OnboardCamera(height_cm=h)
                model = OnboardCameraModel(camera.focal_px, camera.resolution, camera.height_cm)
                localiser = Localiser(frame.image_bgr, (frame.px_per_cm_x, frame.px_per_cm_y),
                                      model, config)
                pid = garden.placement.plants[int(rng.integers(len(garden.placement.plants)))].id
                d = frame.disks[pid]
                a = rng.uniform(0, 2 * math.pi)
                rr = rng.uniform(0, 0.6) * d.radius_cm
                target = (float(np.clip(d.center_cm[0] + rr * math.cos(a), 20, 130)),
                          float(np.clip(d.center_cm[1] + rr * math.sin(a), 20, 130)))
                bias = tuple(float(v) for v in rng.uniform(-args.bias_cm, args.bias_cm, 2))
                trial_id = n

                def capture_at(pos, i, camera=camera, state=state, frame=frame, day=day,
                               trial_id=trial_id, seed=garden.seed, appearance=appearance):
                    if args.view == "warp":
                        return render_onboard(frame, camera, *pos).image_bgr
                    cond = CaptureConditions.draw(seed, day, trial_id * 16 + i)
                    return render_onboard_view(state, appearance, camera, *pos,
                                               conditions=cond,
                                               soil_px_per_cm=PX_PER_CM).image_bgr

                result, truth = asyncio.run(trial(capture_at, localiser, target, bias, times))
                n += 1
                count += 1
                success = result.converged and truth <= 1.0
                ok += success
                iters.append(result.iterations)
                truths.append(truth)
                if not success:
                    print(f"  miss: {garden.name} day {day}, camera {h:g} cm, {result.reason},"
                          f" true error {truth:.2f} cm")
        per_garden[garden.name] = ok / max(count, 1)
        n_ok += ok
        print(f"{garden.name}: {ok}/{count} within 1 cm", flush=True)
    print(f"{n} trials on {len(per_garden)} held-out gardens, days {args.days}, camera heights"
          f" {args.heights_cm} cm, gantry bias up to +-{args.bias_cm:g} cm, view {args.view}")
    print(f"success (converged and truly within 1 cm): {n_ok / n:.1%}; per garden mean"
          f" {statistics.mean(per_garden.values()):.1%}, worst"
          f" {min(per_garden.values()):.1%} ({min(per_garden, key=per_garden.get)})")
    print(f"iterations: mean {statistics.mean(iters):.2f}, max {max(iters)}")
    print(f"true final error: median {statistics.median(truths):.2f} cm,"
          f" max {max(truths):.2f} cm")
    print(f"localisation: median {statistics.median(times) * 1000:.0f} ms,"
          f" p95 {np.percentile(times, 95) * 1000:.0f} ms over {len(times)} calls")
    return 0


if __name__ == "__main__":
    sys.exit(main())
