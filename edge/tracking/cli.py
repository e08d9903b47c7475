"""`polyprune track`: run a bounding-disk tracker over a folder of daily label maps."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from edge.errors import UserError
from edge.garden.state import PLACEMENTS, load_placement
from edge.garden.types import PARAMETER_SETS, load_parameter_set
from edge.tracking.cycle import TRACKERS, make_tracker, read_label_frames


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "track", help="track every plant's bounding disk over a cycle of label maps",
        description=__doc__ + "\n\nLabel maps: RGB PNGs in the paper's label colours, named"
        " day_NNN.png, each spanning the placement's bed.")
    p.add_argument("--labels", type=Path, required=True, help="folder of day_NNN.png label maps")
    p.add_argument("--placement", required=True,
                   help=f"seed placement JSON file or packaged name ({', '.join(PLACEMENTS)})")
    p.add_argument("--tracker", default="kmeans", choices=TRACKERS,
                   help="bounding-disk tracker (default kmeans)")
    p.add_argument("--params", default="calibrated",
                   help=f"simulator parameter set ({', '.join(PARAMETER_SETS)}) or a JSON file")
    p.add_argument("--out", type=Path,
                   help="write every day's tracked state to this JSON file (a list, by day)")
    p.set_defaults(func=run_track)
    p.epilog = ("Prints one line a day: plants with a disk (radius > 0), plants wilting under"
                " cover, their mean radius (cm) and the mean confidence (0..1).")


def run_track(args: argparse.Namespace) -> int:
    if args.tracker not in TRACKERS:
        raise UserError(f"unknown tracker {args.tracker!r} (known: {', '.join(TRACKERS)})")
    placement = load_placement(args.placement)
    params = load_parameter_set(args.params)
    tracker = make_tracker(args.tracker, placement, params)
    states = []
    print(f"{'day':>4} {'with_disk':>9} {'wilting':>8} {'mean_r_cm':>10} {'confidence':>11}")
    for frame in read_label_frames(args.labels, placement.bed):
        tracked = tracker.update(frame)
        states.append(tracked.to_dict())
        g = tracked.garden
        visible = [d.radius_cm for pid, d in g.disks.items() if d.radius_cm > 0]
        wilting = sum(1 for s in g.stages.values() if s.value == "wilting")
        mean_r = sum(visible) / len(visible) if visible else 0.0
        conf = sum(tracked.confidence.values()) / len(tracked.confidence)
        print(f"{g.day:>4} {len(visible):>9} {wilting:>8} {mean_r:>10.2f} {conf:>11.3f}")
    if args.out:
        try:
            args.out.write_text(json.dumps(states, indent=2) + "\n")
        except OSError as exc:
            raise UserError(f"cannot write {args.out}: {exc.strerror}") from None
        print(f"wrote {len(states)} tracked days to {args.out}", file=sys.stderr)
    return 0
