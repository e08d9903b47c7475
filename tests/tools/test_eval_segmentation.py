"""The segmentation scores' conventions for a class absent from a garden's truth."""

from __future__ import annotations

import numpy as np
import pytest

from tools.eval_segmentation import overlap_px, summarise


def test_overlap_counts_intersection_union_and_truth_pixels() -> None:
    truth = np.array([[0, 0, 1, 1], [0, 0, 1, 1]], np.uint8)
    pred = np.array([[0, 2, 1, 1], [0, 0, 1, 0]], np.uint8)
    assert overlap_px(pred, truth, 3) == {0: (3, 5, 4), 1: (3, 4, 4), 2: (0, 1, 0)}


def _garden(per_class_px: dict[str, list[int]]) -> dict[int, dict[str, object]]:
    ious = {c: tp / union for c, (tp, union, _) in per_class_px.items()}
    row = {"mean_iou": float(np.mean(list(ious.values()))),
           "mean_iou_truth_classes": float(np.mean(
               [v for c, v in ious.items() if per_class_px[c][2] > 0])),
           "per_class": ious, "per_class_px": per_class_px}
    return {30: {"no_prior": row, "prior": row}}


def test_per_class_scores_in_three_conventions() -> None:
    results = {
        "a": _garden({"soil": [90, 100, 95], "sorrel": [8, 10, 9]}),
        # sorrel predicted where the truth has none: 0 in the first convention only
        "b": _garden({"soil": [95, 100, 100], "sorrel": [0, 5, 0]}),
        "c": _garden({"soil": [50, 100, 60], "sorrel": [30, 60, 50]}),
    }
    sorrel = summarise(results, [30])["per_class"][30]["sorrel"]
    assert sorrel["gardens"] == 3 and sorrel["truth_gardens"] == 2
    assert sorrel["mean"] == pytest.approx(round((0.8 + 0.0 + 0.5) / 3, 4))
    assert sorrel["worst"] == 0.0
    assert sorrel["mean_truth_gardens"] == pytest.approx(0.65)
    assert sorrel["worst_truth_gardens"] == pytest.approx(0.5)
    assert sorrel["pooled"] == pytest.approx(round(38 / 75, 4))
