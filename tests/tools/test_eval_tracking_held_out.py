"""The tracking evaluation's held-out mode: every tracker scored on held-out gardens."""

from __future__ import annotations

import argparse

from edge.garden.types import load_parameter_set
from edge.perception.segmentation import DEFAULT_MODEL
from tools.eval_tracking import held_out_table


def test_the_held_out_table_has_every_tracker_with_its_worst_garden():
    args = argparse.Namespace(held_out=1, days=22, px_per_cm=2.0, model_labels=False,
                              model=DEFAULT_MODEL)
    text = held_out_table(args, load_parameter_set("calibrated"))
    lines = text.splitlines()
    assert lines[0] == "circle IoU, days 20-22, 1 held-out gardens, true labels"
    blank = lines.index("")
    rows = {line.split()[0]: line.split() for line in lines[2:blank]}
    assert set(rows) == {"bfs", "kmeans", "mixed"}
    for row in rows.values():
        mean, worst = float(row[1]), float(row[2])
        assert 0.0 < worst <= mean <= 1.0 and row[3] == "(held-out-7700001)"
    assert lines[blank + 1] == "per day: mean / worst garden"
    days = {line.split()[0]: line.split(maxsplit=1)[1] for line in lines[blank + 2:]}
    assert set(days) == {"bfs", "kmeans", "mixed"}
    for text_of_days in days.values():
        day20, day22 = text_of_days.split(", ")
        assert day20.startswith("day 20 ") and day22.startswith("day 22 ")
        mean, worst = map(float, day22.split()[2].split("/"))
        assert 0.0 < mean <= 1.0 and mean == worst  # one garden: its mean is its worst
