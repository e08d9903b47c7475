"""The day's estimation with the exported ONNX segmentation model on the twin camera, and
prune points from the heatmap model and the baseline, through the running application."""

from __future__ import annotations

import json

from edge.app.machine import AppState
from edge.app.twin import world_of
from edge.garden.types import plant_catalog
from tests.app.conftest import Probe, local
from tests.app.test_app_mqtt import result


async def test_onnx_segmentation_and_heatmap_prune_points(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12, 5), segmentation="onnx", prune_points="model")
    assert app.pruning.prune_model is not None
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
    # Home Assistant's image entity: the capture with the tracked disks, as a JPEG
    image = await probe.wait_for("/image/overhead")
    assert image.payload[:2] == b"\xff\xd8" and len(image.payload) > 1000
    state = await probe.wait_for("/state", lambda m: m.json()["last_prune"] is not None)
    assert state.json()["last_prune"]["plant"] == "borage_1"
    shares = state.json()["last_metrics"]["normalised"]
    assert shares and set(shares) <= set(plant_catalog().names)  # the placement's types


async def test_visual_servoing_before_the_cut_on_the_twin(make_app, probe: Probe) -> None:
    app = await make_app(local(31, 12, 5), servo=True,
                         camera='source = "twin"\ntwin_px_per_cm = 4.0\npx_per_cm = 4.0')
    assert app.pruning.onboard is not None
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    probe.command("prune", json.dumps({"plant": "kale_1", "rate": 0.2}))
    await probe.wait_for("cmd/prune/result", result("prune", "done"), timeout_s=60)
    record = app.journal.rows("prunes")[0]
    servo = json.loads(record["record"])["servo"]
    assert servo["used"] and servo["iterations"] >= 1 and servo["converged"]
    assert servo["steps"][0]["observed_cm"] is not None  # the on-board view was localised
    # the cut was checked with on-board images of the leaf before and after
    check = json.loads(record["record"])["cut_check"]
    assert check["checked"] and isinstance(check["ncc"], float)
    # and the twin world was cut where the tools went, through the wire
    world = world_of(app.machinery)
    assert world is not None and world.cuts
    assert world.cuts[-1].tool == "rotary" and world.cuts[-1].taken_from("kale_1") >= 1
    # the verdict (NCC of the leaf's region below 0.65) is the system's own; check_cut's
    # discrimination is tested in tests/perception/test_servo.py
    assert isinstance(check["leaf_gone"], bool) and -1.0 <= check["ncc"] <= 1.0


async def _app_that_cannot_servo(make_app, probe: Probe, folder, **perception):
    """An app on the twin camera whose on-board camera gives no image (an upload folder
    that stays empty), with `perception` settings changed, once it is online."""
    from drivers.camera import open_camera

    app = await make_app(local(31, 12, 5), servo=True,
                         camera='source = "twin"\ntwin_px_per_cm = 4.0\npx_per_cm = 4.0')
    if perception:
        app.config = app.config.model_copy(update={
            "perception": app.config.perception.model_copy(update=perception)})
    folder.mkdir(parents=True, exist_ok=True)
    app.pruning.onboard = open_camera(f"dir:{folder}", now=app.clock.now)
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    return app


async def test_failed_servoing_skips_the_cut_by_default(make_app, probe: Probe,
                                                        tmp_path) -> None:
    app = await _app_that_cannot_servo(make_app, probe, tmp_path / "nothing")
    probe.command("prune", json.dumps({"plant": "kale_1", "rate": 0.2}))
    done = await probe.wait_for("cmd/prune/result", result("prune", "done"), timeout_s=60)
    assert done.json()["detail"]["not_cut"] == ["kale_1"]
    rows = app.journal.actions(day=31)
    assert [r.status for r in rows] == ["skipped"] and "not cut: skip" in rows[0].error
    assert app.journal.rows("prunes") == [] and world_of(app.machinery).cuts == []
    failed = await probe.wait_for("/event", lambda m: m.json()["type"] == "servo failed")
    assert failed.json()["then"] == "skip" and failed.json()["reason"]


async def test_failed_servoing_waits_for_the_operators_correction(make_app, probe: Probe,
                                                                  tmp_path) -> None:
    app = await _app_that_cannot_servo(make_app, probe, tmp_path / "nothing",
                                       servo_failure="operator", operator_timeout_s=60.0)
    probe.command("correct", json.dumps({"plant": "kale_1", "skip": True}))
    early = await probe.wait_for("cmd/correct/result", lambda m: True)
    assert early.json()["status"] == "refused" and "waits for a correction" in \
        early.json()["reason"]
    mark = probe.mark()
    probe.command("prune", json.dumps({"plant": "kale_1", "rate": 0.2}))
    needed = await probe.wait_for("/event", lambda m: m.json()["type"] == "operator needed",
                                  timeout_s=30)
    assert needed.json()["plant"] == "kale_1" and "cmd/correct" in needed.json()["answer"]
    probe.command("correct", json.dumps({"plant": "kale_1", "point_cm": [500, 20]}))
    bad = await probe.wait_for("cmd/correct/result", lambda m: m.json()["status"] == "error",
                               after=mark)
    assert "outside the bed" in bad.json()["reason"]
    probe.command("correct", '{"plant": "kale_1"}')
    malformed = await probe.wait_for("cmd/correct/result",
                                     lambda m: "point_cm" in m.json().get("reason", ""),
                                     after=mark)
    assert malformed.json()["status"] == "error"
    center = needed.json()["center_cm"]
    point = [center[0] + 6.0, center[1]]
    probe.command("correct", json.dumps({"plant": "kale_1", "point_cm": point}))
    await probe.wait_for("cmd/correct/result", lambda m: m.json()["status"] == "done",
                         after=mark)
    await probe.wait_for("cmd/prune/result", result("prune", "done"), timeout_s=60)
    record = json.loads(app.journal.rows("prunes")[0]["record"])
    assert record["point_cm"] == point
    assert record["servo"]["decision"].startswith("operator: cut at")


async def test_a_calibrated_cameras_images_are_warped_into_the_bed_frame(make_app, probe: Probe,
                                                                       tmp_path) -> None:
    import os
    import time

    import cv2

    from drivers.sim import GardenAppearance, render_overhead
    from edge.garden.sim import GardenSimulator
    from edge.garden.state import placement_from_dict
    from edge.garden.types import load_parameter_set
    from edge.perception.rectify import bed_to_image
    from edge.perception.servo import OverheadCalibration
    from tests.app.conftest import PLACEMENT

    sim = GardenSimulator(placement_from_dict(PLACEMENT), load_parameter_set("calibrated"), 1)
    sim.run(31)
    bed = render_overhead(sim.state(), GardenAppearance(1), px_per_cm=2.9).image_bgr
    camera = OverheadCalibration(((0.31, -0.02, 25.0), (0.02, 0.31, 40.0)))  # mm -> px
    shot = cv2.warpAffine(bed, bed_to_image(camera, (150.0, 0.0), 2.9), (560, 560))
    folder = tmp_path / "uploads"
    folder.mkdir()
    cv2.imwrite(str(folder / "bed.png"), shot)
    settled = time.time() - 5  # the folder source judges uploads by the real clock
    os.utime(folder / "bed.png", (settled, settled))
    marks = [(150.0, 0.0), (1650.0, 0.0), (150.0, 1500.0), (1650.0, 1500.0)]
    pixels = [camera.to_px(*m) for m in marks]
    app = await make_app(
        local(31, 12, 5), segmentation="onnx",
        camera=f'source = "dir:{folder}"\npx_per_cm = 2.9\nmax_age_s = 86400\n'
               f"[camera.calibration]\ngantry_mm = {[list(m) for m in marks]}\n"
               f"overhead_px = {[list(p) for p in pixels]}\n")
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    probe.command("capture")
    await probe.wait_for("cmd/capture/result", result("capture", "done"), timeout_s=30)
    state = await app.estimate(31)
    assert state is not None
    assert app.sensing.sensing is not None
    assert app.sensing.sensing.image_bgr.shape[:2] == (435, 435)  # 150 cm at 2.9 px/cm
    assert app.sensing.sensing.px_per_cm == (2.9, 2.9)
    archived = app.journal.rows("images")[0]
    assert cv2.imread(archived["path"]).shape[:2] == (560, 560)  # the camera's own image kept


async def test_an_unanswered_operator_call_times_out_on_the_gardens_clock(
        make_app, probe: Probe, tmp_path) -> None:
    import datetime as dt

    app = await _app_that_cannot_servo(make_app, probe, tmp_path / "nothing",
                                       servo_failure="operator", operator_timeout_s=600.0)
    probe.command("prune", json.dumps({"plant": "kale_1", "rate": 0.2}))
    await probe.wait_for("/event", lambda m: m.json()["type"] == "operator needed",
                         timeout_s=30)
    app.clock.jump_to(app.clock.now() + dt.timedelta(seconds=601))  # nobody answered
    done = await probe.wait_for("cmd/prune/result", result("prune", "done"), timeout_s=30)
    assert done.json()["detail"]["not_cut"] == ["kale_1"]
    timed_out = await probe.wait_for("/event", lambda m: m.json()["type"] == "operator timeout")
    assert timed_out.json()["timeout_s"] == 600.0
    assert app.journal.rows("prunes") == []


async def test_servoing_that_would_leave_the_bed_is_a_failed_servoing(make_app, probe: Probe,
                                                                     monkeypatch) -> None:
    """A correction past the bed's edge is refused by the bed's limits: that cut is not
    made (servo_failure = skip), and the session goes on instead of failing."""
    import functools

    import edge.perception.servo as servo
    from edge.perception.servo import Localisation, Localiser, ServoConfig

    def beyond_the_edge(self, image, expected):  # "the camera is 160 cm past the target"
        return Localisation((expected[0], expected[1] + 160.0), 0.0, 0.9)

    monkeypatch.setattr(Localiser, "localise", beyond_the_edge)
    monkeypatch.setattr(servo, "ServoConfig", functools.partial(ServoConfig, max_step_cm=200.0))
    app = await make_app(local(31, 12, 5), servo=True,
                         camera='source = "twin"\ntwin_px_per_cm = 4.0\npx_per_cm = 4.0')
    await probe.wait_for("/availability", lambda m: m.payload == b"online")
    probe.command("prune", json.dumps({"plant": "kale_1", "rate": 0.2}))
    done = await probe.wait_for("cmd/prune/result", lambda m: m.json()["status"] in
                                ("done", "failed"), timeout_s=60)
    assert done.json()["status"] == "done" and done.json()["detail"]["not_cut"] == ["kale_1"]
    failed = await probe.wait_for("/event", lambda m: m.json()["type"] == "servo failed")
    assert "step refused" in failed.json()["reason"] and "outside the bed half" in \
        failed.json()["reason"]
    assert world_of(app.machinery).cuts == []


async def test_a_home_assistant_button_answers_the_cut_that_waits(make_app, probe: Probe,
                                                                  tmp_path) -> None:
    """`{"planned": true}` without a plant (a button's fixed payload) cuts the one cut that
    waits at its planned point."""
    app = await _app_that_cannot_servo(make_app, probe, tmp_path / "nothing",
                                       servo_failure="operator", operator_timeout_s=60.0)
    probe.command("correct", '{"planned": true}')
    early = await probe.wait_for("cmd/correct/result", lambda m: True)
    assert early.json()["status"] == "refused" and "no cut waits" in early.json()["reason"]
    mark = probe.mark()
    probe.command("prune", json.dumps({"plant": "kale_1", "rate": 0.2}))
    needed = await probe.wait_for("/event", lambda m: m.json()["type"] == "operator needed",
                                  timeout_s=30)
    probe.command("correct", '{"planned": true}')
    done = await probe.wait_for("cmd/correct/result", lambda m: m.json()["status"] == "done",
                                after=mark)
    assert done.json()["detail"]["plant"] == "kale_1"
    await probe.wait_for("cmd/prune/result", result("prune", "done"), timeout_s=60)
    record = json.loads(app.journal.rows("prunes")[0]["record"])
    assert record["point_cm"] == needed.json()["planned_point_cm"]
