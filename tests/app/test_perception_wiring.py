"""The day's estimation with the exported ONNX segmentation model on the twin camera, and
prune points from the heatmap model and the baseline, through the running application."""

from __future__ import annotations

import json

from edge.app.machine import AppState
from tests.app.conftest import Probe, local
from tests.app.test_app_mqtt import result


async def test_onnx_segmentation_and_heatmap_prune_points(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12, 5), segmentation="onnx", prune_points="model")
    assert app.prune_model is not None
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    probe.command("prune", json.dumps({"plant": "kale_1", "rate": 0.2}))
    done = await probe.wait_for("cmd/prune/result", lambda m: m.json()["status"] in
                                ("done", "failed"), timeout_s=60)
    states = app.journal.rows("states")
    assert [(s["day"], s["source"]) for s in states] == [(31, "onnx")]
    plan = app.journal.actions(day=31)[0].plan
    assert plan is not None and "point: heatmap model" in plan["reason"]
    assert done.json()["status"] == "done", done.json()
    estimated = await probe.wait_for("/event", lambda m: m.json()["type"] == "state estimated")
    assert 0.0 < estimated.json()["coverage"] <= 1.0
    assert app.machine.state == AppState.IDLE


async def test_baseline_prune_points_come_from_the_image(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12, 5))
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    probe.command("prune", json.dumps({"plant": "borage_1", "rate": 0.15}))
    await probe.wait_for("cmd/prune/result", result("prune", "done"), timeout_s=60)
    plan = app.journal.actions(day=31)[0].plan
    assert plan is not None and plan["tool"] == "rotary"
    assert "point: baseline" in plan["reason"]
    center, point = plan["center_cm"], plan["point_cm"]
    assert 0 < ((point[0] - center[0]) ** 2 + (point[1] - center[1]) ** 2) ** 0.5 \
        < plan["radius_cm"]


async def test_visual_servoing_before_the_cut_on_the_twin(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12, 5), servo=True,
                         camera='source = "twin"\ntwin_px_per_cm = 4.0\npx_per_cm = 4.0')
    assert app.onboard is not None
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    probe.command("prune", json.dumps({"plant": "kale_1", "rate": 0.2}))
    await probe.wait_for("cmd/prune/result", result("prune", "done"), timeout_s=60)
    record = app.journal.rows("prunes")[0]
    servo = json.loads(record["record"])["servo"]
    assert servo["used"] and servo["iterations"] >= 1 and servo["converged"]
    assert servo["steps"][0]["observed_cm"] is not None  # the on-board view was localised
