"""`polyprune segment` and the data-aggregation tool."""

import json
import subprocess
import sys

import cv2
import numpy as np

from drivers.sim import GardenAppearance, render_overhead
from edge.garden.sim import GardenSimulator
from edge.garden.state import GardenState, load_placement
from edge.garden.types import load_parameter_set, plant_catalog
from edge.perception.cli import colour_mask
from tools.aggregate_labels import main as aggregate
from tools.aggregate_labels import mask_to_labels


def _scene(tmp_path):
    sim = GardenSimulator(load_placement("paper-16"), load_parameter_set("calibrated"), 1)
    sim.run(30)
    previous = sim.state()
    sim.step()
    frame = render_overhead(sim.state(), GardenAppearance(1), day=31, px_per_cm=4.0)
    cv2.imwrite(str(tmp_path / "day31.png"), frame.image_bgr)
    (tmp_path / "day30.json").write_text(json.dumps(previous.to_dict()))
    return frame


def _polyprune(*args):
    return subprocess.run([sys.executable, "-m", "edge.cli", *args], capture_output=True,
                          text=True)


def test_segment_command_with_and_without_prior(tmp_path):
    frame = _scene(tmp_path)
    for extra in ([], ["--prior", str(tmp_path / "day30.json")]):
        proc = _polyprune("segment", str(tmp_path / "day31.png"), "--out",
                          str(tmp_path / "mask.png"), "--px-per-cm", "4.0", *extra)
        assert proc.returncode == 0, proc.stderr
        mask = cv2.imread(str(tmp_path / "mask.png"))
        assert mask.shape == frame.image_bgr.shape
        labels = mask_to_labels(mask)
        assert 0.2 < (labels > 0).mean() < 0.99
    assert "with the location prior" in proc.stdout


def test_segment_command_bad_input(tmp_path):
    (tmp_path / "broken.png").write_bytes(b"\x89PNG garbage")
    proc = _polyprune("segment", str(tmp_path / "broken.png"), "--out", str(tmp_path / "m.png"))
    assert proc.returncode == 2 and "is corrupt or not in a format" in proc.stderr
    assert "Traceback" not in proc.stderr
    proc = _polyprune("segment", str(tmp_path / "nope.png"), "--out", str(tmp_path / "m.png"))
    assert proc.returncode == 2 and "does not exist" in proc.stderr


def test_aggregation_propose_then_apply_relabels_a_region(tmp_path):
    cat = plant_catalog()
    labels = np.zeros((60, 80), np.uint8)
    labels[10:30, 10:30] = cat.label_id("kale")
    labels[35:55, 40:70] = cat.label_id("turnip")
    labels[2:4, 2:4] = cat.label_id("sorrel")  # too small to propose
    image = np.full((60, 80, 3), 90, np.uint8)
    cv2.imwrite(str(tmp_path / "img.png"), image)
    cv2.imwrite(str(tmp_path / "pred.png"), colour_mask(labels))
    review = tmp_path / "review"
    assert aggregate(["propose", str(tmp_path / "img.png"), str(tmp_path / "pred.png"),
                      "--out", str(review), "--min-area-px", "20"]) == 0
    doc = json.loads((review / "regions.json").read_text())
    assert sorted(r["predicted_label"] for r in doc["regions"]) == ["kale", "turnip"]
    for r in doc["regions"]:
        if r["predicted_label"] == "turnip":
            r["corrected_label"] = "borage"
    (review / "regions.json").write_text(json.dumps(doc))
    assert aggregate(["apply", str(review), "--out", str(tmp_path / "fixed.png"),
                      "--base-mask", str(tmp_path / "pred.png")]) == 0
    fixed = mask_to_labels(cv2.imread(str(tmp_path / "fixed.png")))
    assert (fixed[35:55, 40:70] == cat.label_id("borage")).all()
    assert (fixed[10:30, 10:30] == cat.label_id("kale")).all()
    assert (fixed[2:4, 2:4] == cat.label_id("sorrel")).all()
    doc["regions"][0]["corrected_label"] = "tomato"
    (review / "regions.json").write_text(json.dumps(doc))
    assert aggregate(["apply", str(review), "--out", str(tmp_path / "x.png")]) == 2


def test_segment_takes_its_scale_from_a_bed_half_capture(tmp_path):
    """Without --px-per-cm a capture spans a bed half: its scale is its size over 150 cm."""
    frame = _scene(tmp_path)
    proc = _polyprune("segment", str(tmp_path / "day31.png"), "--out",
                      str(tmp_path / "mask.png"))
    assert proc.returncode == 0, proc.stderr
    assert f"at {frame.px_per_cm_x:.2f} x {frame.px_per_cm_y:.2f} px/cm" in proc.stdout


def test_segment_prior_from_what_track_writes(tmp_path):
    from edge.tracking.state import TrackedState

    _scene(tmp_path)
    day30 = GardenState.from_dict(json.loads((tmp_path / "day30.json").read_text()))
    ids = [p.id for p in day30.plants]
    tracked = [TrackedState(day30, dict.fromkeys(ids, "kmeans"), dict.fromkeys(ids, 1.0))
               .to_dict()]
    (tmp_path / "states.json").write_text(json.dumps(tracked))
    proc = _polyprune("segment", str(tmp_path / "day31.png"), "--out",
                      str(tmp_path / "mask.png"), "--prior", str(tmp_path / "states.json"))
    assert proc.returncode == 0 and "with the location prior" in proc.stdout, proc.stderr
    proc = _polyprune("segment", str(tmp_path / "day31.png"), "--out",
                      str(tmp_path / "mask.png"), "--prior", str(tmp_path / "states.json"),
                      "--prior-day", "12")
    assert proc.returncode == 2 and "holds no tracked state of day 12" in proc.stderr
