"""tools/eval_tracking.py and tools/bench_tracking.py on tiny inputs."""

import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from edge.tracking import BFSConfig
from edge.tracking.base import SearchBounds
from edge.tracking.bfs import bfs_measure
from tests.tracking.conftest import disk_frame, two_plant_state

TOOLS = Path(__file__).resolve().parents[2] / "tools"


def _load(name: str) -> ModuleType:
    key = f"_tracking_tool_{name}"
    if key in sys.modules:
        return sys.modules[key]
    spec = importlib.util.spec_from_file_location(key, TOOLS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[key] = module
    spec.loader.exec_module(module)
    return module


def test_eval_writes_table_csv_and_plots(tmp_path, paper20, params):
    ev = _load("eval_tracking")
    cycle = ev.render_cycle(paper20, params, days=6, px_per_cm=1.0, seed=0)
    results = {name: ev.evaluate(cycle, make())[0]
               for name, make in ev.default_trackers(paper20, params).items()}
    results["true"], _ = ev.evaluate(cycle, None)
    text = ev.table(results, paper20.type_names)
    assert "kale" in text and "ALL" in text and "mixed" in text
    ev.write_plots(results, tmp_path)
    assert (tmp_path / "fig3.png").stat().st_size > 1000
    assert (tmp_path / "iou.png").stat().st_size > 1000
    true_iou = [r[2] for rows in results["true"].values() for r in rows if not math.isnan(r[2])]
    assert true_iou and all(v == pytest.approx(1.0) for v in true_iou)


def test_synthetic_segmentation_errors_change_about_the_asked_share(paper20):
    ev = _load("eval_tracking")
    state = two_plant_state(10, (12.0, 8.0))
    labels = disk_frame(state, 2.0).labels
    noisy = ev.corrupt_labels(labels, 2.0, 0.1, seed=3)
    plant = labels > 0
    changed = (noisy != labels)[plant].mean()
    assert 0.1 < changed < 0.3
    assert noisy.max() <= 10


def test_per_pixel_baseline_agrees_with_the_ring_search():
    bench = _load("bench_tracking")
    state = two_plant_state(10, (12.0, 7.0))
    frame = disk_frame(state, 3.0)
    bounds = SearchBounds({"a": 14.0, "b": 9.0}, {"a": 6.0, "b": 3.0}, {"a": 20.0, "b": 12.0})
    base = bench.per_pixel_bfs(frame.labels, 3.0, 3.0, state, bounds, ["a", "b"])
    ours = bfs_measure(frame, state, bounds, {"a": 1, "b": 8},
                       BFSConfig(ring_width_cm=1 / 3, occluder_weight=1.0))
    for pid in ("a", "b"):
        assert base[pid] == pytest.approx(ours[pid].radius_cm, abs=0.7)
        assert ours[pid].radius_cm == pytest.approx(state.disks[pid].radius_cm, abs=0.7)
    assert np.isfinite(list(base.values())).all()
