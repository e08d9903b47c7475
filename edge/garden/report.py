"""Tables, CSV and plots of garden cycles: the paper's Table II and Fig. 4 forms."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.garden.cycle import CycleResult
from edge.garden.types import plant_catalog

# BGR line colours for up to six series
_COLOURS = [(180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148),
            (75, 86, 140)]


def table_ii(results: Sequence[CycleResult], type_names: Sequence[str]) -> str:
    """Day-final per-type normalised coverage, then diversity and coverage, one column each."""
    catalog = plant_catalog()
    width = max(12, *(len(r.policy) + 2 for r in results))
    head = f"{'plant type':<15}{'r_max':>6}" + "".join(f"{r.policy:>{width}}" for r in results)
    lines = [head, "-" * len(head)]
    for name in type_names:
        row = f"{name:<15}{catalog.get(name).r_max_cm:>6g}"
        row += "".join(f"{r.final.normalised[name]:>{width}.3f}" for r in results)
        lines.append(row)
    lines.append("-" * len(head))
    lines.append(f"{'DIVERSITY':<21}"
                 + "".join(f"{r.final.diversity:>{width}.3f}" for r in results))
    lines.append(f"{'COVERAGE':<21}" + "".join(f"{r.final.coverage:>{width}.3f}" for r in results))
    lines.append(f"{'prunes':<21}" + "".join(f"{len(r.prunes):>{width}d}" for r in results))
    return "\n".join(lines)


def write_daily_csv(result: CycleResult, type_names: Sequence[str], path: Path) -> None:
    """One row per day: coverage, diversity, then each type's normalised coverage."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["day", "coverage", "diversity", *(f"v_{n}" for n in type_names)])
        for day, m in enumerate(result.metrics, start=1):
            w.writerow([day, f"{m.coverage:.5f}", f"{m.diversity:.5f}",
                        *(f"{m.normalised[n]:.5f}" for n in type_names)])


def results_json(results: Sequence[CycleResult]) -> str:
    doc = {
        r.policy: {
            "final": r.final.to_dict(),
            "daily": [{"day": d, "coverage": m.coverage, "diversity": m.diversity}
                      for d, m in enumerate(r.metrics, start=1)],
            "prunes": [{"day": p.day, "plant": p.decision.plant_id, "rate": p.decision.rate,
                        "radius_before_cm": p.radius_before_cm,
                        "radius_after_cm": p.radius_after_cm,
                        "neighbours_hit": list(p.neighbours_hit), "reason": p.decision.reason}
                       for p in r.prunes],
        }
        for r in results
    }
    return json.dumps(doc, indent=2)


@dataclass(frozen=True)
class Panel:
    """One line chart: its title, its y-axis label (with units) and {series name: values},
    one value per day of the chart (NaN: undefined that day, left out); the y axis runs
    from 0 to `y_max`."""

    title: str
    y_label: str
    series: dict[str, Sequence[float]]
    y_max: float = 1.0


def plot_series(path: Path, panels: Sequence[Panel], days: Sequence[int] | None = None, *,
                marks: Sequence[int] = (), marks_label: str = "prune day",
                x_label: str = "day", size_px: tuple[int, int] = (900, 420)) -> None:
    """Side-by-side line charts as a PNG, y from 0 to each panel's y_max: x is the day
    (`days`, by default 1..n), `marks` are days drawn as dashed verticals, and the legend
    is under the plot so it hides no line. Undefined values (NaN) break their line."""
    import cv2  # here: OpenCV costs `polyprune sim --json` a tenth of its start-up

    n = max((len(v) for p in panels for v in p.series.values()), default=1)
    days = list(days) if days is not None else list(range(1, n + 1))
    names = list(dict.fromkeys(name for p in panels for name in p.series))
    legend_rows = (len(names) + 2) // 3 + (1 if marks else 0)
    pw, ph = size_px
    ph += 20 * legend_rows
    img = np.full((ph, pw * len(panels), 3), 255, np.uint8)
    font, black, grey = cv2.FONT_HERSHEY_SIMPLEX, (0, 0, 0), (150, 150, 150)
    first, last = (days[0], days[-1]) if days else (0, 1)
    span = max(last - first, 1)
    step = next(s for s in (1, 2, 5, 10, 20, 50, 100, 10**9) if span / s <= 8)
    for k, panel in enumerate(panels):
        ox = k * pw
        left, right, top, bottom = ox + 70, ox + pw - 20, 40, size_px[1] - 50

        def x_of(day: float, left: int = left, right: int = right) -> int:
            return round(left + (right - left) * (day - first) / span)

        def y_of(value: float, top: int = top, bottom: int = bottom,
                 y_max: float = panel.y_max) -> int:
            return round(bottom - (bottom - top) * float(np.clip(value / y_max, 0, 1)))

        cv2.rectangle(img, (left, top), (right, bottom), black, 1)
        cv2.putText(img, panel.title, (left, 28), font, 0.6, black, 1, cv2.LINE_AA)
        for t in range(0, 11, 2):
            y = y_of(t / 10 * panel.y_max)
            cv2.line(img, (left - 4, y), (left, y), black, 1)
            cv2.putText(img, f"{t / 10 * panel.y_max:.1f}", (left - 34, y + 4), font, 0.4,
                        black, 1)
        label_size = cv2.getTextSize(panel.y_label, font, 0.45, 1)[0]
        label = np.full((label_size[1] + 8, label_size[0] + 4, 3), 255, np.uint8)
        cv2.putText(label, panel.y_label, (2, label_size[1] + 2), font, 0.45, black, 1,
                    cv2.LINE_AA)
        label = cv2.rotate(label, cv2.ROTATE_90_COUNTERCLOCKWISE)
        y0 = max(top, (top + bottom - label.shape[0]) // 2)
        h = min(label.shape[0], ph - y0)
        img[y0:y0 + h, ox + 4:ox + 4 + label.shape[1]] = label[:h]
        tick = first - first % step + (step if first % step else 0)
        while tick <= last:
            x = x_of(tick)
            cv2.line(img, (x, bottom), (x, bottom + 4), black, 1)
            cv2.putText(img, str(tick), (x - 8, bottom + 18), font, 0.4, black, 1)
            tick += step
        cv2.putText(img, x_label, ((left + right) // 2 - 10, bottom + 38), font, 0.45, black,
                    1, cv2.LINE_AA)
        for mark in marks:
            if first <= mark <= last:
                x = x_of(mark)
                for y in range(top, bottom, 8):
                    cv2.line(img, (x, y), (x, min(y + 4, bottom)), grey, 1)
        for name, values in panel.series.items():
            colour = _COLOURS[names.index(name) % len(_COLOURS)]
            run: list[tuple[int, int]] = []
            for day, value in [*zip(days, values, strict=False), (None, math.nan)]:
                if day is not None and math.isfinite(float(value)):
                    run.append((x_of(day), y_of(float(value))))
                    continue
                if len(run) > 1:
                    cv2.polylines(img, [np.array(run, np.int32)], False, colour, 2,
                                  cv2.LINE_AA)
                elif run:
                    cv2.circle(img, run[0], 2, colour, -1)
                run = []
    legend_top = size_px[1] + 4
    column_w = pw * len(panels) // 3
    for j, name in enumerate(names):
        x, y = 70 + column_w * (j % 3), legend_top + 20 * (j // 3)
        colour = _COLOURS[j % len(_COLOURS)]
        cv2.line(img, (x, y), (x + 24, y), colour, 2, cv2.LINE_AA)
        cv2.putText(img, name, (x + 30, y + 5), font, 0.45, black, 1, cv2.LINE_AA)
    if marks:
        x, y = 70, legend_top + 20 * ((len(names) + 2) // 3)
        for dash in range(0, 24, 8):
            cv2.line(img, (x + dash, y), (x + dash + 4, y), grey, 1)
        cv2.putText(img, marks_label, (x + 30, y + 5), font, 0.45, black, 1, cv2.LINE_AA)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")


def plot_cycles(results: Sequence[CycleResult], path: Path) -> None:
    """Coverage and diversity over the days, one line per policy (like the paper's Fig. 4);
    diversity is left out of days with no canopy (undefined)."""
    prune_days = sorted({p.day for r in results for p in r.prunes})
    plot_series(path, [
        Panel("coverage c(t)", "fraction of the bed covered",
              {r.policy: [m.coverage for m in r.metrics] for r in results}),
        Panel("diversity d(t)", "normalised entropy (0-1)",
              {r.policy: [m.diversity if m.coverage > 0 else math.nan for m in r.metrics]
               for r in results}),
    ], marks=prune_days)
