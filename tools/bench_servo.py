#!/usr/bin/env python3
"""Visual servoing on the twin: success rate, iterations and time per localisation.

Each trial takes a rendered garden day (30..60, calibrated simulator), a prune target on a
random plant, an on-board camera at one of several heights, and a gantry whose position
is off by an unknown bias (up to `--bias-cm` on each axis, as a mapping from overhead
pixels to gantry coordinates that ignores plant height would be). The servo loop commands
the gantry, the twin renders what the on-board camera really sees, and the loop localises
it in the overhead image. A trial succeeds when the loop reports convergence and the
camera truly is within 1 cm of the target.

    python tools/bench_servo.py [--trials 60]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import statistics
import sys
import time

import numpy as np

from drivers.sim import GardenAppearance, OnboardCamera, render_onboard, render_overhead
from edge.garden.placement import random_placement
from edge.garden.sim import GardenSimulator
from edge.garden.types import load_parameter_set, plant_catalog
from edge.perception.servo import Localiser, LocaliserConfig, OnboardCameraModel, servo_to


async def trial(frame, localiser: Localiser, camera: OnboardCamera, target, bias, times):
    actual = {"pos": (0.0, 0.0)}

    async def move(cmd):
        actual["pos"] = (cmd[0] + bias[0], cmd[1] + bias[1])

    async def capture():
        return render_onboard(frame, camera, *actual["pos"]).image_bgr

    def locate(image, expected):
        t0 = time.perf_counter()
        try:
            return localiser.localise(image, expected)
        finally:
            times.append(time.perf_counter() - t0)

    result = await servo_to(target, target, move, capture, locate)
    truth = math.dist(actual["pos"], target)
    return result, truth


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--days", default="30,40,50,60")
    ap.add_argument("--heights-cm", default="55,70,85", help="on-board camera heights")
    ap.add_argument("--bias-cm", type=float, default=6.0)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--keep-fraction", type=float, default=LocaliserConfig.keep_fraction)
    ap.add_argument("--fine-factor", type=float, default=LocaliserConfig.fine_factor)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    days = [int(d) for d in args.days.split(",")]
    heights = [float(h) for h in args.heights_cm.split(",")]
    placement = random_placement(plant_catalog().names, rng, name="servo")
    sim = GardenSimulator(placement, load_parameter_set("calibrated"), args.seed)
    appearance = GardenAppearance(args.seed)
    frames = {}
    for _ in range(max(days)):
        sim.step()
        if sim.day in days:
            frames[sim.day] = render_overhead(sim.state(), appearance, px_per_cm=11.6)
    ok, iters, times, truths = 0, [], [], []
    per_trial = max(1, args.trials // (len(days) * len(heights)))
    n = 0
    for day, frame in frames.items():
        for h in heights:
            camera = OnboardCamera(height_cm=h)
            model = OnboardCameraModel(camera.focal_px, camera.resolution, camera.height_cm)
            config = LocaliserConfig(keep_fraction=args.keep_fraction,
                                     fine_factor=args.fine_factor)
            localiser = Localiser(frame.image_bgr, (frame.px_per_cm_x, frame.px_per_cm_y), model,
                                  config)
            for _ in range(per_trial):
                pid = placement.plants[int(rng.integers(len(placement.plants)))].id
                d = frame.disks[pid]
                a = rng.uniform(0, 2 * math.pi)
                rr = rng.uniform(0, 0.6) * d.radius_cm
                target = (float(np.clip(d.center_cm[0] + rr * math.cos(a), 20, 130)),
                          float(np.clip(d.center_cm[1] + rr * math.sin(a), 20, 130)))
                bias = tuple(float(v) for v in rng.uniform(-args.bias_cm, args.bias_cm, 2))
                result, truth = asyncio.run(trial(frame, localiser, camera, target, bias, times))
                n += 1
                success = result.converged and truth <= 1.0
                ok += success
                iters.append(result.iterations)
                truths.append(truth)
                if not success:
                    print(f"  miss: day {day}, camera {h:g} cm, {result.reason},"
                          f" true error {truth:.2f} cm")
    print(f"{n} trials over days {args.days}, camera heights {args.heights_cm} cm,"
          f" gantry bias up to +-{args.bias_cm:g} cm")
    print(f"success (converged and truly within 1 cm): {ok / n:.1%}")
    print(f"iterations: mean {statistics.mean(iters):.2f}, max {max(iters)}")
    print(f"true final error: median {statistics.median(truths):.2f} cm,"
          f" max {max(truths):.2f} cm")
    print(f"localisation: median {statistics.median(times) * 1000:.0f} ms,"
          f" p95 {np.percentile(times, 95) * 1000:.0f} ms over {len(times)} calls")
    return 0


if __name__ == "__main__":
    sys.exit(main())
