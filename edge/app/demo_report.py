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
import math
from pathlib import Path

import numpy as np

from drivers.sim.world import GardenWorld
from edge.app.demo import DemoRun, HalfRun
from edge.app.garden_report import (
    OVERLAY_DAYS,
    PAPER_1L,
    PAPER_1R,
    HalfReport,
    collect_journal,
    csv_value,
    day_figures,
    day_series,
    fmt_figure,
    mean_finite,
    prune_lines,
    type_table,
    write_overlays,
    write_prunes,
    write_table,
)
from edge.app.twin import world_of
from edge.garden.report import Panel, plot_series
from edge.tracking.metrics import disk_ious

NEAR_EMPTY_COVERAGE = 0.05  # true coverage under which a day's perception errors are apart
# the paper's shears cycles (2L / 2R, day 60, section VIII)
PAPER_SHEARS = {"diversity": 0.94, "coverage": 0.84}


def _world(run: HalfRun) -> GardenWorld:
    world = world_of(run.app.machinery)
    if world is None:
        raise RuntimeError(f"demo half {run.name} has no twin world")
    return world


def collect(run: HalfRun, journal_path: Path) -> HalfReport:
    """One half's report data: what its journal holds, as for a real garden, and the
    twin world's truth beside it (image and disk figures, true disks, what each cut took)."""
    out = collect_journal(journal_path, run.name)
    world = _world(run)
    for day, metrics in world.seen.items():
        out.truth[day] = day_figures(metrics.coverage, metrics.diversity, metrics.normalised)
    for day, (_, metrics) in world.history.items():
        out.disks_truth[day] = day_figures(metrics.coverage, metrics.diversity,
                                           metrics.normalised)
    for day, state in out.states.items():
        true_state = world.history.get(day, (None, None))[0]
        if true_state is None:
            continue
        out.true_states[day] = true_state
        ious = [v for pid, v in disk_ious(state, true_state.disks).items()
                if true_state.disks[pid].radius_cm >= 1.0 and math.isfinite(v)]
        if ious:
            out.tracking_iou[day] = float(np.mean(ious))
    cuts = list(world.cuts)
    for prune in out.prunes:
        point = prune["point_cm"]
        world_cut = None
        if point is not None and prune["status"] == "done":
            near = [c for c in cuts if c.day == prune["day"] and
                    math.dist(c.point_cm, point) < 1.5]
            if near:
                world_cut = near[0]
                cuts.remove(world_cut)
        prune["world_leaves_taken"] = ({p.plant_id: len(p.taken) for p in world_cut.plants
                                        if p.taken} if world_cut else {})
    return out


def table_ii(unpruned: HalfReport, pruned: HalfReport
             ) -> tuple[str, list[list[str | float | None]]]:
    """Day-final v_i per type: pipeline and image truth of both halves beside the paper's
    1L / 1R, then diversity and coverage (with the true disks', the simulator's view, too).
    The markdown table, and its rows as numbers (None: not measured) for the CSV."""
    ud, pd = unpruned.last_day(), pruned.last_day()
    return type_table([
        ("paper 1L", PAPER_1L), ("unpruned", unpruned.pipeline.get(ud, {})),
        ("unpruned truth", unpruned.truth.get(ud, {})),
        ("unpruned disks", unpruned.disks_truth.get(ud, {})),
        ("paper 1R", PAPER_1R), ("pruned", pruned.pipeline.get(pd, {})),
        ("pruned truth", pruned.truth.get(pd, {})),
        ("pruned disks", pruned.disks_truth.get(pd, {}))])


def write_report(run: DemoRun) -> Path:
    """Write the report folder of `run`; the summary's path."""
    out = run.options.out
    halves = [collect(h, out / h.name / "journal.sqlite") for h in run.halves]
    unpruned, pruned = halves
    days = sorted(set(unpruned.pipeline) | set(pruned.pipeline))

    panels = []
    for key, title, y_label in (("coverage", "coverage c(t)", "fraction of the bed covered"),
                                ("diversity", "diversity d(t)", "normalised entropy (0-1)")):
        panels.append(Panel(title, y_label, {
            f"{h.name}": day_series(days, h.pipeline, key) for h in halves} | {
            f"{h.name} (image truth)": day_series(days, h.truth, key) for h in halves} | {
            f"{h.name} (true disks)": day_series(days, h.disks_truth, key) for h in halves}))
    plot_series(out / "coverage_diversity.png", panels, days,
                marks=sorted({int(p["day"]) for p in pruned.prunes}))

    with (out / "series.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["day", "half", "coverage", "diversity", "true_coverage",
                    "true_diversity", "disk_coverage", "disk_diversity", "tracking_iou"])
        for h in halves:
            for d in days:
                p, t, k = h.pipeline.get(d, {}), h.truth.get(d, {}), h.disks_truth.get(d, {})
                w.writerow([csv_value(v) for v in (
                    d, h.name, p.get("coverage"), p.get("diversity"), t.get("coverage"),
                    t.get("diversity"), k.get("coverage"), k.get("diversity"),
                    h.tracking_iou.get(d))])

    table_md = write_table(out, table_ii(unpruned, pruned))
    write_prunes(out / "prunes.csv", pruned.prunes + unpruned.prunes,
                 extra=("world_leaves_taken",))
    overlays = write_overlays(out, halves, OVERLAY_DAYS)
    summary = out / "summary.md"
    summary.write_text(_summary(run, halves, table_md, overlays))
    return summary


def _summary(run: DemoRun, halves: list[HalfReport], table_md: str,
             overlays: list[str]) -> str:
    o = run.options
    unpruned, pruned = halves
    done = [p for p in pruned.prunes if p["status"] == "done"]
    hurt = [p for p in done if any(k != p["plant"] for k in p["world_leaves_taken"])]
    missed = [p for p in done if p["plant"] not in p["world_leaves_taken"]]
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
        prune_lines(pruned.prunes)
        + f" In the world, {len(done) - len(missed)} cuts took leaves of the plant chosen,"
        f" {len(missed)} missed it and {len(hurt)} also took leaves of a neighbour. Every cut"
        " is in [prunes.csv](prunes.csv).",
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
            cov = mean_finite([abs(h.pipeline[d]["coverage"] - h.truth[d]["coverage"])
                         for d in days])
            div = mean_finite([abs(h.pipeline[d]["diversity"] - h.truth[d]["diversity"])
                         for d in days])
            iou = mean_finite([h.tracking_iou[d] for d in days if d in h.tracking_iou])
            lines.append(f"| {h.name} | {what}: {days[0]}-{days[-1]} ({len(days)}) | "
                         f"{fmt_figure(cov)} | {fmt_figure(div)} | {fmt_figure(iou)} |")
    lines += ["", "Per day: [series.csv](series.csv)."]
    if overlays:
        lines += ["", "## Overhead images: tracked disks, true disks and cut points (Fig. 1)", ""]
        lines += [f"![{name}]({name})" for name in overlays]
    lines += ["", "Journals (SQLite, `polyprune journal list --db ...`): "
              "[unpruned](unpruned/journal.sqlite), [pruned](pruned/journal.sqlite); "
              "captures under `unpruned/images/` and `pruned/images/`.", ""]
    return "\n".join(lines)
