"""The demo is the same every time: same options, same figures (issue 18). The two halves
are the same garden until the first cut, and two runs agree on every row of the report."""

from __future__ import annotations

import asyncio
import csv
from pathlib import Path

from edge.app.demo import DemoOptions, run_demo
from edge.app.demo_report import write_report


def _report(out: Path) -> tuple[list[dict[str, str]], list[dict[str, str]]]:
    options = DemoOptions(days=31, start_day=29, out=out, first_prune_day=30,
                          prune_every_days=5)
    write_report(asyncio.run(run_demo(options)))
    with (out / "series.csv").open() as f:
        series = list(csv.DictReader(f))
    with (out / "prunes.csv").open() as f:
        prunes = list(csv.DictReader(f))
    return series, prunes


def test_two_runs_of_the_same_options_give_the_same_report(tmp_path: Path) -> None:
    first_series, first_prunes = _report(tmp_path / "first")
    second_series, second_prunes = _report(tmp_path / "second")
    assert first_prunes and first_series
    assert second_series == first_series
    assert second_prunes == first_prunes
    day29 = [{k: v for k, v in row.items() if k != "half"} for row in first_series
             if row["day"] == "29"]
    assert len(day29) == 2 and day29[0] == day29[1]  # both halves, before any cut
