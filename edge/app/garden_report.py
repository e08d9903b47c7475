"""A garden's report from its journal and archived captures: the paper's figures for a
real garden, any cycle, any day range. The demo's report is built on the same parts.

    summary.md              one page: day-final figures against the paper, prunes, water
    coverage_diversity.png  c(t) and d(t) as the overhead images gave them and as the
                            tracked disks give them (Fig. 4), prune days marked; water per day
    table_ii.md / .csv      the last day's v_i per type beside the paper's 1L and 1R
    overlay_day<N>.png      captures with the tracked disks and that day's cut points (Fig. 1)
    prunes.csv              every planned cut: outcome, servoing, leaf gone, depth
    doses.csv               every dose: day, plant, mL
    series.csv              per day: image and disk coverage / diversity, cuts, water
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from edge.app.journal import Journal
from edge.app.overlay import CUT_BGR, dashed_circle, draw_garden
from edge.errors import UserError
from edge.garden.calibration import TABLE_II_1L, TABLE_II_1L_TOTALS, TABLE_II_1R, TABLE_II_1R_TOTALS
from edge.garden.metrics import metrics_from_state
from edge.garden.report import Panel, plot_series
from edge.garden.state import GardenState
from edge.garden.types import plant_catalog

OVERLAY_DAYS = (20, 30, 40)
PRUNE_FIELDS = ["day", "plant", "status", "error", "reason", "point_cm", "radius_cm",
                "servo_converged", "servo_iterations", "servo_error_cm", "leaf_gone",
                "depth_cm"]
# the paper's Table II figures as report columns
PAPER_1L = {"normalised": TABLE_II_1L, **TABLE_II_1L_TOTALS}
PAPER_1R = {"normalised": TABLE_II_1R, **TABLE_II_1R_TOTALS}

Figures = Mapping[str, Any]  # {"coverage": c, "diversity": d, "normalised": {type: v_i}}
Rectifier = Callable[[np.ndarray, GardenState], np.ndarray]


@dataclass
class HalfReport:
    """One garden (bed half) by day: its image figures (`pipeline`), its tracked disks'
    figures (`disks`), states, captures, prunes and doses; the twin's truth where known."""

    name: str
    cycle: int = 0
    pipeline: dict[int, dict[str, Any]] = field(default_factory=dict)
    disks: dict[int, dict[str, Any]] = field(default_factory=dict)
    truth: dict[int, dict[str, Any]] = field(default_factory=dict)
    disks_truth: dict[int, dict[str, float]] = field(default_factory=dict)
    tracking_iou: dict[int, float] = field(default_factory=dict)
    states: dict[int, GardenState] = field(default_factory=dict)
    true_states: dict[int, GardenState] = field(default_factory=dict)
    images: dict[int, Path] = field(default_factory=dict)
    prunes: list[dict[str, Any]] = field(default_factory=list)
    doses: list[dict[str, Any]] = field(default_factory=list)
    missing_images: list[str] = field(default_factory=list)

    def last_day(self) -> int:
        return max(self.pipeline, default=max(self.states, default=0))

    @property
    def sessions(self) -> int:
        """Days on which a cut was planned and ended (done, skipped or failed)."""
        return len({p["day"] for p in self.prunes if p["status"] in ("done", "skipped",
                                                                      "failed")})

    def water_ml(self) -> dict[int, float]:
        """mL given per day."""
        out: dict[int, float] = {}
        for dose in self.doses:
            out[dose["day"]] = out.get(dose["day"], 0.0) + float(dose["dose_ml"])
        return out


def defined_diversity(coverage: float, diversity: float) -> float:
    """The diversity as reports show it: NaN (undefined, 0 / 0) on a bed without any canopy,
    where the metrics give 0.0."""
    return float(diversity) if coverage > 0 else float("nan")


def day_figures(coverage: float, diversity: float, normalised: Mapping[str, float]
                ) -> dict[str, Any]:
    """A day's figures as the report holds them, the diversity as `defined_diversity` (so
    left out of plots, tables and CSVs on a day without any canopy)."""
    return {"coverage": float(coverage), "diversity": defined_diversity(coverage, diversity),
            "normalised": {k: float(v) for k, v in normalised.items()}}


def csv_value(value: Any) -> Any:
    """A value as the report's CSVs write it: empty where not measured or undefined."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    return value


def find_image(journaled: str, cycle: int, day: int, images_dir: Path | None) -> Path | None:
    """The archived capture of a journal row: where the journal says, else under
    `images_dir` as the archive lays it out (c<cycle>/d<day>/<name>, d<day>/<name> or
    <name>); None when none of these exists."""
    path = Path(journaled)
    candidates = [path]
    if images_dir is not None:
        candidates += [images_dir / f"c{cycle}" / f"d{day:03d}" / path.name,
                       images_dir / f"d{day:03d}" / path.name, images_dir / path.name]
    return next((c for c in candidates if c.is_file()), None)


def journal_cycles(journal: Journal) -> list[int]:
    """The cycles the journal holds anything of."""
    found: set[int] = set()
    for table in ("tasks", "states", "actions", "images"):
        found |= {int(r["cycle"]) for r in journal.rows(table)}
    return sorted(found)


def collect_journal(journal_path: Path, name: str, *, cycle: int | None = None,
                    first_day: int | None = None, last_day: int | None = None,
                    images_dir: Path | None = None) -> HalfReport:
    """One garden's report data from its journal (`cycle`: default the latest; the days
    from `first_day` to `last_day`, inclusive, default all; `images_dir`: where the
    archived captures are now)."""
    if not journal_path.is_file():
        raise UserError(f"no journal at {journal_path}")
    with Journal(journal_path) as journal:
        cycles = journal_cycles(journal)
        if not cycles:
            raise UserError(f"{journal_path}: the journal is empty")
        if cycle is None:
            cycle = cycles[-1]
        elif cycle not in cycles:
            raise UserError(f"{journal_path}: no cycle {cycle} (cycles: "
                            f"{', '.join(map(str, cycles))})")
        first = first_day if first_day is not None else -(2**31)
        last = last_day if last_day is not None else 2**31
        if first > last:
            raise UserError(f"the first day {first} is after the last day {last}")

        def rows(table: str) -> list[dict[str, Any]]:
            return [r for r in journal.rows(table, cycle) if first <= int(r["day"]) <= last]

        out = HalfReport(name, cycle)
        for row in rows("metrics"):
            out.pipeline[int(row["day"])] = day_figures(row["coverage"], row["diversity"],
                                                        json.loads(row["normalised"]))
        for row in rows("states"):
            state = GardenState.from_dict(json.loads(row["state"]))
            day = int(row["day"])
            out.states[day] = state
            m = metrics_from_state(state)
            out.disks[day] = day_figures(m.coverage, m.diversity, m.normalised)
        for row in rows("images"):
            if row["status"] == "ok" and row["path"]:
                day = int(row["day"])
                found = find_image(row["path"], cycle, day, images_dir)
                if found is None:
                    out.missing_images.append(row["path"])
                else:
                    out.images[day] = found  # the day's last capture
        prune_rows = {r["action_key"]: r for r in rows("prunes")}
        for action in journal.actions(cycle):
            if not action.action.startswith("prune") or not first <= action.day <= last:
                continue
            plan = action.plan or {}
            record = json.loads(prune_rows[action.key]["record"]) \
                if action.key in prune_rows else (action.result or {})
            servo = record.get("servo") or {}
            check = record.get("cut_check") or {}
            out.prunes.append({
                "day": action.day, "plant": action.plant, "status": action.status,
                "error": action.error or "", "reason": plan.get("reason", ""),
                "point_cm": record.get("point_cm") or plan.get("point_cm"),
                "radius_cm": plan.get("radius_cm"),
                "servo_converged": servo.get("converged"),
                "servo_iterations": servo.get("iterations"),
                "servo_error_cm": servo.get("error_cm"),
                "leaf_gone": check.get("leaf_gone"),
                "depth_cm": record.get("depth_cm"),
            })
        out.doses = [{"day": int(r["day"]), "plant": r["plant"], "dose_ml": r["dose_ml"]}
                     for r in rows("doses")]
    if not out.states and not out.pipeline:
        where = "".join(f" {word} day {day}" for word, day in (("from", first_day),
                                                                 ("to", last_day))
                        if day is not None)
        raise UserError(f"{journal_path}: cycle {cycle} has no estimated day{where}")
    return out


def fmt_figure(value: float | None, digits: int = 3) -> str:
    """A figure to `digits` decimals, "-" when not measured or undefined."""
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def type_table(columns: Sequence[tuple[str, Figures]]
               ) -> tuple[str, list[list[str | float | None]]]:
    """v_i per type, then diversity and coverage, one column per (header, figures): the
    markdown table, and its rows as numbers (None: not measured) for a CSV."""
    head = ["plant type", *(header for header, _ in columns)]
    rows: list[list[str | float | None]] = []
    for name in plant_catalog().names:
        rows.append([name, *(figures.get("normalised", {}).get(name)
                             for _, figures in columns)])
    for key in ("diversity", "coverage"):
        rows.append([key, *(figures.get(key) for _, figures in columns)])

    def cell(value: str | float | None, bold: bool) -> str:
        text = value if isinstance(value, str) else fmt_figure(value)
        return f"**{text}**" if bold and isinstance(value, str) else text

    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(cell(v, r[0] in ("diversity", "coverage")) for v in r) + " |"
              for r in rows]
    return "\n".join(lines), [head, *rows]


def write_table(out: Path, table: tuple[str, list[list[str | float | None]]]) -> str:
    """table_ii.md and table_ii.csv (numbers, empty where not measured); the markdown."""
    markdown, rows = table
    (out / "table_ii.md").write_text(markdown + "\n")
    with (out / "table_ii.csv").open("w", newline="") as f:
        csv.writer(f).writerows([[csv_value(v) for v in row] for row in rows])
    return markdown


def write_prunes(path: Path, prunes: Sequence[dict[str, Any]], extra: Sequence[str] = ()
                 ) -> None:
    """prunes.csv: one row per planned cut (JSON for the point and `extra` columns)."""
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, [*PRUNE_FIELDS, *extra])
        writer.writeheader()
        for row in prunes:
            writer.writerow({**row, "point_cm": json.dumps(row["point_cm"]),
                             **{k: json.dumps(row.get(k)) for k in extra}})


def label_panel(image: np.ndarray, text: str) -> np.ndarray:
    """`image` with `text` on a black band at its top left."""
    out = image.copy()
    cv2.rectangle(out, (0, 0), (min(out.shape[1], 12 + 11 * len(text)), 26), (0, 0, 0), -1)
    cv2.putText(out, text, (6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1,
                cv2.LINE_AA)
    return out


def colour_key(width: int, types: Sequence[str], *, truth: bool = True) -> np.ndarray:
    """The overlays' colour key: what each mark is, and each type's colour."""
    font, black = cv2.FONT_HERSHEY_SIMPLEX, (0, 0, 0)
    places, x, row = [], 10, 0  # the type entries, wrapped to the width
    for name in types:
        entry_w = 26 + 8 * len(name)
        if x + entry_w > width and x > 10:
            x, row = 10, row + 1
        places.append((name, x, 34 + 20 * row))
        x += entry_w
    key = np.full((54 + 20 * row, width, 3), 255, np.uint8)
    cv2.circle(key, (16, 16), 9, (80, 80, 80), 2, cv2.LINE_AA)
    cv2.putText(key, "tracked disk (type colour)", (32, 21), font, 0.45, black, 1, cv2.LINE_AA)
    x = 250
    if truth:
        key[6:28, x:x + 24] = (90, 90, 90)
        dashed_circle(key, (x + 12, 16), 9, (255, 255, 255))
        cv2.putText(key, "true disk", (x + 30, 21), font, 0.45, black, 1, cv2.LINE_AA)
        x += 130
    cv2.line(key, (x, 9), (x + 14, 23), CUT_BGR, 2, cv2.LINE_AA)
    cv2.line(key, (x, 23), (x + 14, 9), CUT_BGR, 2, cv2.LINE_AA)
    cv2.putText(key, "cut point that day", (x + 22, 21), font, 0.45, black, 1, cv2.LINE_AA)
    catalog = plant_catalog()
    for name, x, y in places:
        r, g, b = catalog.get(name).label_rgb
        cv2.rectangle(key, (x, y), (x + 14, y + 14), (b, g, r), -1)
        cv2.putText(key, name, (x + 18, y + 12), font, 0.4, black, 1, cv2.LINE_AA)
    return key


def overlay_panel(half: HalfReport, day: int, rectify: Rectifier | None = None
                  ) -> np.ndarray | None:
    """The day's capture with the tracked disks (the true ones too, on the twin) and the
    day's done cuts, labelled; None when the capture is missing or unreadable."""
    path = half.images.get(day)
    image = cv2.imread(str(path)) if path is not None else None
    if image is None:
        return None
    state = half.states.get(day)
    if rectify is not None and state is not None:
        image = rectify(image, state)
    cuts = [tuple(p["point_cm"]) for p in half.prunes
            if p["day"] == day and p["status"] == "done" and p["point_cm"]]
    drawn = draw_garden(image, state, half.true_states.get(day), cuts)
    return label_panel(drawn, f"{half.name}, day {day}")


def write_overlays(out: Path, halves: Sequence[HalfReport], days: Sequence[int],
                   rectify: Rectifier | None = None) -> list[str]:
    """overlay_day<N>.png for each of `days` every half has a capture of; the names."""
    written = []
    for day in days:
        panels = [overlay_panel(h, day, rectify) for h in halves]
        if any(p is None for p in panels):
            continue
        height = max(p.shape[0] for p in panels if p is not None)
        row = np.hstack([cv2.copyMakeBorder(p, 0, height - p.shape[0], 0, 8,
                                            cv2.BORDER_CONSTANT, value=(255, 255, 255))
                         for p in panels if p is not None])
        reference = next((s for h in halves for s in (h.states.get(day),
                                                       h.true_states.get(day)) if s), None)
        types = list(dict.fromkeys(p.type for p in reference.plants)) if reference else []
        truth = any(day in h.true_states for h in halves)
        name = f"overlay_day{day}.png"
        cv2.imwrite(str(out / name), np.vstack([row, colour_key(row.shape[1], types,
                                                                truth=truth)]))
        written.append(name)
    return written


def overlay_days(half: HalfReport, wanted: Sequence[int] | None = None) -> list[int]:
    """The days to draw: `wanted`, else the paper's days 20/30/40 the garden has
    captures of, else up to three days spread over those it has."""
    if wanted:
        return list(wanted)
    have = sorted(day for day in half.images if day in half.states)
    paper = [d for d in OVERLAY_DAYS if d in have]
    if paper or len(have) <= 3:
        return paper or have
    return [have[round(i * (len(have) - 1) / 2)] for i in range(3)]


def day_series(days: Sequence[int], data: Mapping[int, Mapping[str, Any]], key: str
               ) -> list[float]:
    """`key` of each of `days` in `data` (NaN where not measured)."""
    return [float(data.get(d, {}).get(key, float("nan"))) for d in days]


def mean_finite(values: Sequence[float]) -> float:
    """The mean of the finite values, NaN when there are none."""
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def write_garden_report(half: HalfReport, out: Path, *, title: str,
                        overlay_on: Sequence[int] | None = None,
                        rectify: Rectifier | None = None) -> Path:
    """The report folder of one garden (see the module docstring); the summary's path."""
    out.mkdir(parents=True, exist_ok=True)
    days = sorted(set(half.pipeline) | set(half.disks))
    water = half.water_ml()
    prune_days = sorted({int(p["day"]) for p in half.prunes if p["status"] == "done"})
    panels = [Panel(chart, y_label, {"image (segmentation)": day_series(days, half.pipeline, key),
                                     "tracked disks": day_series(days, half.disks, key)})
              for key, chart, y_label in (
                  ("coverage", "coverage c(t)", "fraction of the bed covered"),
                  ("diversity", "diversity d(t)", "normalised entropy (0-1)"))]
    if water:
        litres = [water.get(d, 0.0) / 1000.0 for d in days]
        panels.append(Panel("water given", "litres per day", {"water": litres},
                            y_max=max(1.0, math.ceil(1.25 * max(litres)))))
    plot_series(out / "coverage_diversity.png", panels, days, marks=prune_days)

    with (out / "series.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["day", "coverage", "diversity", "disk_coverage", "disk_diversity",
                         "cuts_done", "water_ml"])
        for d in days:
            p, k = half.pipeline.get(d, {}), half.disks.get(d, {})
            cuts = sum(1 for x in half.prunes if x["day"] == d and x["status"] == "done")
            writer.writerow([csv_value(v) for v in (
                d, p.get("coverage"), p.get("diversity"), k.get("coverage"),
                k.get("diversity"), cuts, water.get(d, 0.0))])
    last = half.last_day()
    table = write_table(out, type_table([
        ("paper 1L (no pruning)", PAPER_1L), ("paper 1R (rotary)", PAPER_1R),
        (f"day {last}: image", half.pipeline.get(last, {})),
        (f"day {last}: tracked disks", half.disks.get(last, {}))]))
    write_prunes(out / "prunes.csv", half.prunes)
    with (out / "doses.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, ["day", "plant", "dose_ml"])
        writer.writeheader()
        writer.writerows(half.doses)
    overlays = write_overlays(out, [half], overlay_days(half, overlay_on), rectify)
    summary = out / "summary.md"
    summary.write_text(_summary(half, title, table, overlays, days, water))
    return summary


def prune_lines(prunes: Sequence[dict[str, Any]]) -> str:
    """One sentence on the cuts: planned, done, not cut, failed, the on-board check."""
    done = [p for p in prunes if p["status"] == "done"]
    not_cut = [p for p in prunes if p["status"] == "skipped"]
    failed = [p for p in prunes if p["status"] == "failed"]
    gone = [p for p in done if p["leaf_gone"]]
    chosen: dict[str, int] = {}
    for p in prunes:
        kind = p["plant"].rsplit("_", 1)[0]
        chosen[kind] = chosen.get(kind, 0) + 1
    chosen_text = ", ".join(f"{k} {v}" for k, v in sorted(chosen.items(), key=lambda kv: -kv[1]))
    checked = [p for p in done if p["leaf_gone"] is not None]
    return (f"{len(prunes)} cuts planned over {len({p['day'] for p in prunes})} days:"
            f" {len(done)} done, {len(not_cut)} not cut (servoing failed: skipped),"
            f" {len(failed)} failed." + (f" Chosen types: {chosen_text}." if chosen else "")
            + (f" The on-board check saw the leaf gone after {len(gone)} of {len(checked)}"
               " checked cuts." if checked else ""))


def _summary(half: HalfReport, title: str, table: str, overlays: Sequence[str],
             days: Sequence[int], water: Mapping[int, float]) -> str:
    last = half.last_day()
    lines = [
        f"# {title}",
        "",
        f"Cycle {half.cycle}, days {days[0]}-{days[-1]} ({len(days)} estimated). Coverage"
        " and diversity as the paper measured them: each pixel of the overhead image"
        " owned by the visible plant type the segmentation gives it (\"image\"); beside"
        " them the same figures of the tracked bounding disks (the simulator's view).",
        "",
        "![coverage, diversity and water](coverage_diversity.png)",
        "",
        f"## Day {last}: normalised coverage per type (Table II)",
        "",
        table,
        "",
        "## Prunes and water",
        "",
        prune_lines(half.prunes) + " Every cut is in [prunes.csv](prunes.csv).",
        "",
        f"Water: {sum(water.values()) / 1000.0:.1f} L in {len(half.doses)} doses over"
        f" {len(water)} days (mean {mean_finite(list(water.values())):.0f} mL a watered day);"
        " every dose is in [doses.csv](doses.csv). Per day: [series.csv](series.csv).",
    ]
    if overlays:
        lines += ["", "## Overhead images: tracked disks and cut points (Fig. 1)", ""]
        lines += [f"![{name}]({name})" for name in overlays]
    if half.missing_images:
        lines += ["", f"{len(half.missing_images)} journaled captures were not found (give"
                  " `--images` the archive folder), e.g. `" + half.missing_images[0] + "`."]
    return "\n".join(lines) + "\n"
