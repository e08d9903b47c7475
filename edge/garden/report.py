"""Tables, CSV and plots of garden cycles: the paper's Table II and Fig. 4 forms."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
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


def plot_series(path: Path, panels: Sequence[tuple[str, dict[str, Sequence[float]]]],
                x_label: str = "day", size_px: tuple[int, int] = (900, 380)) -> None:
    """Side-by-side line plots (one panel per (title, {series: values})) as a PNG, 0..1 y axis."""
    import cv2  # here: OpenCV costs `polyprune sim --json` a tenth of its start-up

    pw, ph = size_px
    img = np.full((ph, pw * len(panels), 3), 255, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for k, (title, series) in enumerate(panels):
        ox = k * pw
        left, right, top, bottom = ox + 60, ox + pw - 20, 40, ph - 45
        cv2.rectangle(img, (left, top), (right, bottom), (0, 0, 0), 1)
        cv2.putText(img, title, (left, 28), font, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
        n = max((len(v) for v in series.values()), default=1)
        for t in range(0, 11, 2):
            y = bottom - (bottom - top) * t / 10
            cv2.line(img, (left - 4, int(y)), (left, int(y)), (0, 0, 0), 1)
            cv2.putText(img, f"{t / 10:.1f}", (ox + 22, int(y) + 4), font, 0.4, (0, 0, 0), 1)
        for d in range(0, n + 1, 10):
            x = left + (right - left) * d / max(n, 1)
            cv2.line(img, (int(x), bottom), (int(x), bottom + 4), (0, 0, 0), 1)
            cv2.putText(img, str(d), (int(x) - 8, bottom + 18), font, 0.4, (0, 0, 0), 1)
        cv2.putText(img, x_label, ((left + right) // 2 - 10, ph - 8), font, 0.45, (0, 0, 0), 1)
        for j, (name, values) in enumerate(series.items()):
            colour = _COLOURS[j % len(_COLOURS)]
            pts = np.array([
                (left + (right - left) * (i + 1) / max(n, 1),
                 bottom - (bottom - top) * float(np.clip(v, 0, 1)))
                for i, v in enumerate(values)
            ], np.int32)
            if len(pts) > 1:
                cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
            cv2.putText(img, name, (left + 10, top + 20 + 18 * j), font, 0.5, colour, 1,
                        cv2.LINE_AA)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")


def plot_cycles(results: Sequence[CycleResult], path: Path) -> None:
    """Coverage and diversity over the days, one line per policy (like the paper's Fig. 4)."""
    plot_series(path, [
        ("coverage c(t)", {r.policy: [m.coverage for m in r.metrics] for r in results}),
        ("diversity d(t)", {r.policy: [m.diversity for m in r.metrics] for r in results}),
    ])
