"""`polyprune farm report`: the farm's beds side by side, from the store.

Per bed, its chosen cycle's last estimated day (day 60 of a whole cycle) as Table II: each
type's share, diversity and coverage, beside the paper's 1L and 1R; the cuts and the water
of the cycle; then the mean and the worst bed. Over time, each bed's diversity and
coverage (with many beds: the farm's mean, lowest and highest).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from edge.app.garden_report import PAPER_1L, PAPER_1R, fmt_figure, type_table
from edge.errors import UserError
from edge.garden.report import Panel, plot_series

LINES_PER_BED_MAX = 8  # more beds than this are drawn as the farm's mean, lowest, highest


@dataclass
class BedCycle:
    """One bed's cycle as the store holds it."""

    bed: str
    cycle: int
    series: dict[int, dict[str, Any]] = field(default_factory=dict)  # day -> figures
    cuts: int = 0
    water_ml: float = 0.0
    availability: str | None = None

    @property
    def last_day(self) -> int:
        return max(self.series, default=0)

    def final(self) -> dict[str, Any]:
        return self.series.get(self.last_day, {})


def load(conn: Any, beds: list[str] | None = None, cycle: int | None = None
         ) -> list[BedCycle]:
    """Every bed's cycle (`cycle`, default each bed's latest) from the store."""
    known = [row[0] for row in conn.execute("SELECT bed FROM beds ORDER BY bed")]
    if beds:
        missing = sorted(set(beds) - set(known))
        if missing:
            raise UserError(f"no bed {', '.join(missing)} in the store (beds: "
                            f"{', '.join(known) or 'none yet'})")
        known = [b for b in known if b in beds]
    out = []
    for bed in known:
        chosen = cycle
        if chosen is None:
            row = conn.execute("SELECT max(cycle) FROM states WHERE bed = %s", (bed,)
                               ).fetchone()
            chosen = row[0] if row else None
        if chosen is None:
            continue
        item = BedCycle(bed, int(chosen))
        for day, coverage, diversity, normalised in conn.execute(
                "SELECT day, coverage, diversity, normalised FROM states WHERE bed = %s AND "
                "cycle = %s ORDER BY day", (bed, chosen)):
            shares = normalised if isinstance(normalised, dict) else json.loads(normalised)
            item.series[int(day)] = {"coverage": coverage, "diversity": diversity,
                                     "normalised": shares}
        item.cuts = int(conn.execute("SELECT count(*) FROM prunes WHERE bed = %s AND "
                                     "cycle = %s", (bed, chosen)).fetchone()[0])
        item.water_ml = float(conn.execute("SELECT coalesce(sum(dose_ml), 0) FROM doses "
                                           "WHERE bed = %s AND cycle = %s", (bed, chosen)
                                           ).fetchone()[0])
        row = conn.execute("SELECT availability FROM beds WHERE bed = %s", (bed,)).fetchone()
        item.availability = row[0] if row else None
        out.append(item)
    return out


def _mean_of(beds: list[BedCycle]) -> dict[str, Any]:
    finals = [b.final() for b in beds if b.final()]
    if not finals:
        return {}
    types = {t for f in finals for t in f.get("normalised", {})}
    return {"coverage": sum(f["coverage"] for f in finals) / len(finals),
            "diversity": sum(f["diversity"] for f in finals) / len(finals),
            "normalised": {t: sum(f["normalised"].get(t, 0.0) for f in finals) / len(finals)
                           for t in types}}


def summary_lines(beds: list[BedCycle]) -> list[str]:
    """The printed report: one line per bed, then the farm's mean and worst."""
    lines = [f"{'bed':<16} {'cycle':>5} {'day':>4} {'diversity':>9} {'coverage':>8} "
             f"{'cuts':>5} {'water L':>8}  availability"]
    for b in beds:
        final = b.final()
        lines.append(f"{b.bed:<16} {b.cycle:>5} {b.last_day:>4} "
                     f"{fmt_figure(final.get('diversity')):>9} "
                     f"{fmt_figure(final.get('coverage')):>8} {b.cuts:>5} "
                     f"{b.water_ml / 1000:>8.1f}  {b.availability or '-'}")
    if beds:
        mean = _mean_of(beds)
        worst = min((b for b in beds if b.final()), key=lambda b: b.final()["diversity"],
                    default=None)
        lines.append(f"{'mean':<16} {'':>5} {'':>4} {fmt_figure(mean.get('diversity')):>9} "
                     f"{fmt_figure(mean.get('coverage')):>8} "
                     f"{sum(b.cuts for b in beds) / len(beds):>5.1f} "
                     f"{sum(b.water_ml for b in beds) / len(beds) / 1000:>8.1f}")
        if worst is not None:
            lines.append(f"lowest diversity: {worst.bed} "
                         f"({fmt_figure(worst.final()['diversity'])} on day {worst.last_day})")
        lines.append(f"paper 1L / 1R: diversity {PAPER_1L['diversity']:.3f} / "
                     f"{PAPER_1R['diversity']:.3f}, coverage {PAPER_1L['coverage']:.3f} / "
                     f"{PAPER_1R['coverage']:.3f}")
    return lines


def write_farm_report(beds: list[BedCycle], out: Path) -> list[str]:
    """farm_table_ii.md / .csv, series.csv and farm.png into `out`; the file names."""
    out.mkdir(parents=True, exist_ok=True)
    columns = [("paper 1L", PAPER_1L), ("paper 1R", PAPER_1R)]
    columns += [(f"{b.bed} (c{b.cycle} d{b.last_day})", b.final()) for b in beds]
    columns.append(("farm mean", _mean_of(beds)))
    markdown, rows = type_table(columns)
    (out / "farm_table_ii.md").write_text(markdown + "\n")
    with (out / "farm_table_ii.csv").open("w", newline="") as f:
        csv.writer(f).writerows([["" if v is None else v for v in row] for row in rows])
    days = sorted({d for b in beds for d in b.series})
    with (out / "series.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["bed", "cycle", "day", "coverage", "diversity"])
        for b in beds:
            for d, figures in sorted(b.series.items()):
                writer.writerow([b.bed, b.cycle, d, figures["coverage"], figures["diversity"]])
    written = ["farm_table_ii.md", "farm_table_ii.csv", "series.csv"]
    if days:
        panels = []
        for key, title, y_label in (("diversity", "diversity d(t)", "normalised entropy (0-1)"),
                                    ("coverage", "coverage c(t)", "fraction of the bed covered")):
            per_bed = {b.bed: [float(b.series.get(d, {}).get(key, math.nan)) for d in days]
                       for b in beds}
            if len(beds) > LINES_PER_BED_MAX:
                columns_by_day = list(zip(*per_bed.values(), strict=True))
                finite = [[v for v in col if math.isfinite(v)] for col in columns_by_day]
                per_bed = {
                    "farm mean": [sum(c) / len(c) if c else math.nan for c in finite],
                    "lowest bed": [min(c) if c else math.nan for c in finite],
                    "highest bed": [max(c) if c else math.nan for c in finite]}
            panels.append(Panel(title, y_label, per_bed))
        plot_series(out / "farm.png", panels, days)
        written.append("farm.png")
    return written
