"""The demo's report folder, from what the pipeline produced (the apps' events and
journals) with the twin world's truth beside it.

    summary.md                 one page: totals against the paper, links to the rest
    coverage_diversity.png     c(t) and d(t) of both halves, pipeline and truth (Fig. 4)
    table_ii.md / .csv         day-final v_i per type, both halves, pipeline / truth / paper
    overlay_day<N>.png         overhead images with the tracked disks (Fig. 1), both halves
    prunes.csv                 every planned cut: outcome, servoing, leaf gone, what the
                               world lost
    series.csv                 per day and half: pipeline and true coverage / diversity,
                               mean circle IoU of the tracked disks against the true ones
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from drivers.sim.world import GardenWorld
from edge.app.demo import DemoRun, HalfRun
from edge.app.journal import Journal
from edge.app.overlay import CUT_BGR, dashed_circle, draw_garden
from edge.app.twin import world_of
from edge.garden.calibration import TABLE_II_1L, TABLE_II_1L_TOTALS, TABLE_II_1R, TABLE_II_1R_TOTALS
from edge.garden.report import Panel, plot_series
from edge.garden.state import GardenState
from edge.garden.types import plant_catalog
from edge.tracking.metrics import disk_ious

OVERLAY_DAYS = (20, 30, 40)
NEAR_EMPTY_COVERAGE = 0.05  # true coverage under which a day's perception errors are apart
# the paper's shears cycles (2L / 2R, day 60, section VIII)
PAPER_SHEARS = {"diversity": 0.94, "coverage": 0.84}


@dataclass
class HalfReport:
    """One half's figures by day: pipeline, truth, tracking error; its prunes."""

    name: str
    pipeline: dict[int, dict[str, Any]] = field(default_factory=dict)
    truth: dict[int, dict[str, Any]] = field(default_factory=dict)
    disks_truth: dict[int, dict[str, float]] = field(default_factory=dict)
    tracking_iou: dict[int, float] = field(default_factory=dict)
    states: dict[int, GardenState] = field(default_factory=dict)
    true_states: dict[int, GardenState] = field(default_factory=dict)
    images: dict[int, Path] = field(default_factory=dict)
    prunes: list[dict[str, Any]] = field(default_factory=list)
    sessions: int = 0

    def last_day(self) -> int:
        return max(self.pipeline, default=0)


def _world(run: HalfRun) -> GardenWorld:
    world = world_of(run.app.machinery)
    if world is None:
        raise RuntimeError(f"demo half {run.name} has no twin world")
    return world


def collect(run: HalfRun, journal_path: Path) -> HalfReport:
    """One half's report data from its events, journal and world."""
    out = HalfReport(run.name)
    for event in run.events:
        if event["type"] == "state estimated":
            out.pipeline[int(event["day"])] = {"coverage": event["coverage"],
                                               "diversity": event["diversity"],
                                               "normalised": event.get("normalised", {})}
        elif event["type"] == "prune session" and (event.get("pruned") or event.get("failed")
                                                   or event.get("not_cut")):
            out.sessions += 1
    world = _world(run)
    for day, metrics in world.seen.items():
        out.truth[day] = {"coverage": float(metrics.coverage),
                          "diversity": float(metrics.diversity),
                          "normalised": {k: float(v) for k, v in metrics.normalised.items()}}
    for day, (_, metrics) in world.history.items():
        out.disks_truth[day] = {"coverage": float(metrics.coverage),
                                "diversity": float(metrics.diversity),
                                "normalised": {k: float(v)
                                               for k, v in metrics.normalised.items()}}
    with Journal(journal_path) as journal:
        for row in journal.rows("states"):
            state = GardenState.from_dict(json.loads(row["state"]))
            out.states[int(row["day"])] = state
            true_state = world.history.get(int(row["day"]), (None, None))[0]
            if true_state is not None:
                out.true_states[int(row["day"])] = true_state
                ious = [v for pid, v in disk_ious(state, true_state.disks).items()
                        if true_state.disks[pid].radius_cm >= 1.0 and math.isfinite(v)]
                if ious:
                    out.tracking_iou[int(row["day"])] = float(np.mean(ious))
        for row in journal.rows("images"):
            if row["status"] == "ok" and row["path"]:
                out.images[int(row["day"])] = Path(row["path"])  # the day's last capture
        prune_rows = {r["action_key"]: r for r in journal.rows("prunes")}
        cuts = list(world.cuts)
        for action in journal.actions():
            if not action.action.startswith("prune"):
                continue
            plan = action.plan or {}
            record = json.loads(prune_rows[action.key]["record"]) \
                if action.key in prune_rows else (action.result or {})
            servo = record.get("servo") or {}
            check = record.get("cut_check") or {}
            point = record.get("point_cm") or plan.get("point_cm")
            world_cut = None
            if point is not None and action.status == "done":
                near = [c for c in cuts if c.day == action.day and
                        math.dist(c.point_cm, point) < 1.5]
                if near:
                    world_cut = near[0]
                    cuts.remove(world_cut)
            out.prunes.append({
                "day": action.day, "plant": action.plant, "status": action.status,
                "error": action.error or "", "reason": plan.get("reason", ""),
                "point_cm": point, "radius_cm": plan.get("radius_cm"),
                "servo_converged": servo.get("converged"),
                "servo_iterations": servo.get("iterations"),
                "servo_error_cm": servo.get("error_cm"),
                "leaf_gone": check.get("leaf_gone"),
                "depth_cm": record.get("depth_cm"),
                "world_leaves_taken": ({p.plant_id: len(p.taken) for p in world_cut.plants
                                        if p.taken} if world_cut else {}),
            })
    return out


def _fmt(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.3f}"


def table_ii(unpruned: HalfReport, pruned: HalfReport
             ) -> tuple[str, list[list[str | float | None]]]:
    """Day-final v_i per type: pipeline and image truth of both halves beside the paper's
    1L / 1R, then diversity and coverage (with the true disks', the simulator's view, too).
    The markdown table, and its rows as numbers (None: not measured) for the CSV."""
    head = ["plant type", "paper 1L", "unpruned", "unpruned truth", "unpruned disks",
            "paper 1R", "pruned", "pruned truth", "pruned disks"]
    rows: list[list[str | float | None]] = []
    ud, pd = unpruned.last_day(), pruned.last_day()
    u_truth, p_truth = unpruned.truth.get(ud, {}), pruned.truth.get(pd, {})
    u_disks, p_disks = unpruned.disks_truth.get(ud, {}), pruned.disks_truth.get(pd, {})
    for name in plant_catalog().names:
        rows.append([name, TABLE_II_1L[name],
                     unpruned.pipeline.get(ud, {}).get("normalised", {}).get(name),
                     u_truth.get("normalised", {}).get(name),
                     u_disks.get("normalised", {}).get(name),
                     TABLE_II_1R[name],
                     pruned.pipeline.get(pd, {}).get("normalised", {}).get(name),
                     p_truth.get("normalised", {}).get(name),
                     p_disks.get("normalised", {}).get(name)])
    for key in ("diversity", "coverage"):
        rows.append([key, TABLE_II_1L_TOTALS[key], unpruned.pipeline.get(ud, {}).get(key),
                     u_truth.get(key), u_disks.get(key), TABLE_II_1R_TOTALS[key],
                     pruned.pipeline.get(pd, {}).get(key), p_truth.get(key),
                     p_disks.get(key)])

    def cell(value: str | float | None, bold: bool) -> str:
        text = value if isinstance(value, str) else _fmt(value)
        return f"**{text}**" if bold and isinstance(value, str) else text

    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(cell(v, r[0] in ("diversity", "coverage")) for v in r) + " |"
              for r in rows]
    return "\n".join(lines), [head, *rows]


def _overlay(image_path: Path, state: GardenState | None, truth: GardenState | None,
             cuts_cm: list[tuple[float, float]]) -> np.ndarray | None:
    """The capture with the true disks, the tracked disks and the day's cut points."""
    image = cv2.imread(str(image_path))
    if image is None:
        return None
    return draw_garden(image, state, truth, cuts_cm)


def _label(image: np.ndarray, text: str) -> np.ndarray:
    out = image.copy()
    cv2.rectangle(out, (0, 0), (min(out.shape[1], 12 + 11 * len(text)), 26), (0, 0, 0), -1)
    cv2.putText(out, text, (6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1,
                cv2.LINE_AA)
    return out


def _key(width: int, types: list[str]) -> np.ndarray:
    """The overlays' colour key: what each mark is, and each type's colour."""
    key = np.full((54, width, 3), 255, np.uint8)
    font, black = cv2.FONT_HERSHEY_SIMPLEX, (0, 0, 0)
    cv2.circle(key, (16, 16), 9, (80, 80, 80), 2, cv2.LINE_AA)
    cv2.putText(key, "tracked disk (type colour)", (32, 21), font, 0.45, black, 1, cv2.LINE_AA)
    key[6:28, 250:274] = (90, 90, 90)
    dashed_circle(key, (262, 16), 9, (255, 255, 255))
    cv2.putText(key, "true disk", (280, 21), font, 0.45, black, 1, cv2.LINE_AA)
    cv2.line(key, (380, 9), (394, 23), CUT_BGR, 2, cv2.LINE_AA)
    cv2.line(key, (380, 23), (394, 9), CUT_BGR, 2, cv2.LINE_AA)
    cv2.putText(key, "cut point that day", (402, 21), font, 0.45, black, 1, cv2.LINE_AA)
    catalog, x = plant_catalog(), 10
    for name in types:
        r, g, b = catalog.get(name).label_rgb
        cv2.rectangle(key, (x, 34), (x + 14, 48), (b, g, r), -1)
        cv2.putText(key, name, (x + 18, 46), font, 0.4, black, 1, cv2.LINE_AA)
        x += 26 + 8 * len(name)
    return key


def write_overlays(out: Path, halves: list[HalfReport]) -> list[str]:
    """overlay_day<N>.png for the overlay days both halves have; the file names."""
    written = []
    for day in OVERLAY_DAYS:
        panels = []
        for half in halves:
            path = half.images.get(day)
            cuts = [tuple(p["point_cm"]) for p in half.prunes
                    if p["day"] == day and p["status"] == "done" and p["point_cm"]]
            image = _overlay(path, half.states.get(day), half.true_states.get(day),
                             cuts) if path else None
            if image is not None:
                panels.append(_label(image, f"{half.name}, day {day}"))
        if len(panels) == len(halves):
            height = max(p.shape[0] for p in panels)
            panels = [cv2.copyMakeBorder(p, 0, height - p.shape[0], 0, 8, cv2.BORDER_CONSTANT,
                                         value=(255, 255, 255)) for p in panels]
            row = np.hstack(panels)
            reference = next((s for h in halves for s in (h.states.get(day),
                                                           h.true_states.get(day)) if s), None)
            types = list(dict.fromkeys(p.type for p in reference.plants)) if reference else []
            name = f"overlay_day{day}.png"
            cv2.imwrite(str(out / name), np.vstack([row, _key(row.shape[1], types)]))
            written.append(name)
    return written


def write_report(run: DemoRun) -> Path:
    """Write the report folder of `run`; the summary's path."""
    out = run.options.out
    halves = [collect(h, out / h.name / "journal.sqlite") for h in run.halves]
    unpruned, pruned = halves
    days = sorted(set(unpruned.pipeline) | set(pruned.pipeline))

    def series(data: dict[int, dict[str, Any]], key: str) -> list[float]:
        """`key` of each day in `data` (NaN where not measured)."""
        return [float(data.get(d, {}).get(key, float("nan"))) for d in days]

    panels = []
    for key, title, y_label in (("coverage", "coverage c(t)", "fraction of the bed covered"),
                                ("diversity", "diversity d(t)", "normalised entropy (0-1)")):
        panels.append(Panel(title, y_label, {
            f"{h.name}": series(h.pipeline, key) for h in halves} | {
            f"{h.name} (image truth)": series(h.truth, key) for h in halves} | {
            f"{h.name} (true disks)": series(h.disks_truth, key) for h in halves}))
    plot_series(out / "coverage_diversity.png", panels, days,
                marks=sorted({int(p["day"]) for p in pruned.prunes}))

    with (out / "series.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["day", "half", "coverage", "diversity", "true_coverage",
                    "true_diversity", "disk_coverage", "disk_diversity", "tracking_iou"])
        for h in halves:
            for d in days:
                p, t, k = h.pipeline.get(d, {}), h.truth.get(d, {}), h.disks_truth.get(d, {})
                w.writerow([d, h.name, p.get("coverage"), p.get("diversity"),
                            t.get("coverage"), t.get("diversity"), k.get("coverage"),
                            k.get("diversity"), h.tracking_iou.get(d)])

    table_md, table_rows = table_ii(unpruned, pruned)
    (out / "table_ii.md").write_text(table_md + "\n")
    with (out / "table_ii.csv").open("w", newline="") as f:
        csv.writer(f).writerows([["" if v is None else v for v in row]
                                 for row in table_rows])

    prune_fields = ["day", "plant", "status", "error", "reason", "point_cm", "radius_cm",
                    "servo_converged", "servo_iterations", "servo_error_cm", "leaf_gone",
                    "depth_cm", "world_leaves_taken"]
    with (out / "prunes.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, prune_fields)
        w.writeheader()
        for row in pruned.prunes + unpruned.prunes:
            w.writerow({**row, "point_cm": json.dumps(row["point_cm"]),
                        "world_leaves_taken": json.dumps(row["world_leaves_taken"])})
    overlays = write_overlays(out, halves)
    summary = out / "summary.md"
    summary.write_text(_summary(run, halves, table_md, overlays))
    return summary


def _mean(values: list[float]) -> float:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _summary(run: DemoRun, halves: list[HalfReport], table_md: str,
             overlays: list[str]) -> str:
    o = run.options
    unpruned, pruned = halves
    done = [p for p in pruned.prunes if p["status"] == "done"]
    not_cut = [p for p in pruned.prunes if p["status"] == "skipped"]
    failed = [p for p in pruned.prunes if p["status"] == "failed"]
    gone = [p for p in done if p["leaf_gone"]]
    hurt = [p for p in done if any(k != p["plant"] for k in p["world_leaves_taken"])]
    missed = [p for p in done if p["plant"] not in p["world_leaves_taken"]]
    chosen: dict[str, int] = {}
    for p in pruned.prunes:
        kind = p["plant"].rsplit("_", 1)[0]
        chosen[kind] = chosen.get(kind, 0) + 1
    chosen_text = ", ".join(f"{k} {v}" for k, v in sorted(chosen.items(), key=lambda kv: -kv[1]))
    paper = ("the paper's 1R (rotary): diversity 0.970, coverage 0.784" if o.tool == "rotary"
             else f"the paper's 2L / 2R (shears): diversity {PAPER_SHEARS['diversity']}, "
                  f"coverage {PAPER_SHEARS['coverage']}")
    lines = [
        "# polyprune demo: two bed halves on the digital twin",
        "",
        f"Days {o.start_day}-{o.days} of a cycle from the paper's seed placement (paper-20),"
        f" the {o.tool} as pruning tool, pruning from day {o.first_prune_day} every"
        f" {o.prune_every_days} days. Both halves are the same garden (same seeds, same"
        " germination); the left one is left to grow, the right one is pruned by the analytic"
        " policy. Everything except the truth columns comes from the pipeline: rendered image"
        f" -> {o.segmentation} segmentation with the location prior -> mixed bounding-disk"
        " tracking -> policy -> prune point -> visual servoing -> gantry and tool commands on"
        " the serial wire (firmware emulator) -> the world. The truth is the twin world's own:"
        " coverage and diversity of the exact label map of the image the pipeline saw, and"
        " for tracking the plants' true disks (`series.csv` also has the metrics of the true"
        f" disks, the simulator's canopy). Wall time: {run.seconds:.0f} s.",
        "",
        "![coverage and diversity](coverage_diversity.png)",
        "",
        f"## Day {unpruned.last_day()}: normalised coverage per type (Table II)",
        "",
        table_md,
        "",
        f"For comparison: the paper's 1L (no pruning): diversity 0.856, coverage 0.924;"
        f" {paper}.",
        "",
        "## Prunes",
        "",
        f"{len(pruned.prunes)} cuts planned over {pruned.sessions} sessions: {len(done)} done,"
        f" {len(not_cut)} not cut (servoing failed: skipped), {len(failed)} failed."
        f" Chosen types: {chosen_text}."
        f" The on-board check saw the leaf gone after {len(gone)} of {len(done)} cuts; in the"
        f" world, {len(done) - len(missed)} cuts took leaves of the plant chosen, {len(missed)}"
        f" missed it and {len(hurt)} also took leaves of a neighbour. Every cut is in"
        " [prunes.csv](prunes.csv).",
        "",
        "## Perception against the truth",
        "",
        f"Days whose true canopy covers under {NEAR_EMPTY_COVERAGE:.0%} of the bed (seedlings:"
        " a few pixels decide the diversity) are counted apart.",
        "",
        "| half | days | mean abs coverage error | mean abs diversity error | mean circle"
        " IoU of tracked disks |",
        "|---|---|---|---|---|",
    ]
    for h in halves:
        measured = sorted(set(h.pipeline) & set(h.truth))
        near_empty = [d for d in measured if h.truth[d]["coverage"] < NEAR_EMPTY_COVERAGE]
        grown = [d for d in measured if d not in near_empty]
        for days, what in ((near_empty, "near-empty"), (grown, "the rest")):
            if not days:
                continue
            cov = _mean([abs(h.pipeline[d]["coverage"] - h.truth[d]["coverage"])
                         for d in days])
            div = _mean([abs(h.pipeline[d]["diversity"] - h.truth[d]["diversity"])
                         for d in days])
            iou = _mean([h.tracking_iou[d] for d in days if d in h.tracking_iou])
            lines.append(f"| {h.name} | {what}: {days[0]}-{days[-1]} ({len(days)}) | "
                         f"{_fmt(cov)} | {_fmt(div)} | {_fmt(iou)} |")
    lines += ["", "Per day: [series.csv](series.csv)."]
    if overlays:
        lines += ["", "## Overhead images: tracked disks, true disks and cut points (Fig. 1)", ""]
        lines += [f"![{name}]({name})" for name in overlays]
    lines += ["", "Journals (SQLite, `polyprune journal list --db ...`): "
              "[unpruned](unpruned/journal.sqlite), [pruned](pruned/journal.sqlite); "
              "captures under `unpruned/images/` and `pruned/images/`.", ""]
    return "\n".join(lines)
