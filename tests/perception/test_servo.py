"""Visual servoing: calibration, localisation in the overhead image, the loop, cut checks."""

import asyncio
import itertools
import math

import numpy as np
import pytest

from drivers.sim import (
    CaptureConditions,
    GardenAppearance,
    OnboardCamera,
    render_onboard,
    render_onboard_view,
    render_overhead,
)
from edge.garden.sim import GardenSimulator
from edge.garden.state import load_placement
from edge.garden.types import load_parameter_set
from edge.perception.servo import (
    LocalisationFailed,
    Localiser,
    OnboardCameraModel,
    OverheadCalibration,
    ServoConfig,
    check_cut,
    servo_to,
)

PX_PER_CM = 8.0


@pytest.fixture(scope="module")
def scene():
    sim = GardenSimulator(load_placement("paper-20"), load_parameter_set("calibrated"), 2)
    sim.run(40)
    frame = render_overhead(sim.state(), GardenAppearance(2), day=40, px_per_cm=PX_PER_CM)
    camera = OnboardCamera(height_cm=70.0, resolution=(320, 240))
    model = OnboardCameraModel(camera.focal_px, camera.resolution, camera.height_cm)
    return frame, camera, Localiser(frame.image_bgr, (PX_PER_CM, PX_PER_CM), model)


@pytest.fixture(scope="module")
def held_out_scene():
    """A held-out garden on day 45 and a capture of it drawn from the camera's own pose."""
    from tools.heldout import held_out_gardens

    garden = held_out_gardens(1)[0]
    sim = GardenSimulator(garden.placement, load_parameter_set("calibrated"), garden.seed)
    sim.run(45)
    state, appearance = sim.state(), GardenAppearance(garden.seed)
    frame = render_overhead(state, appearance, px_per_cm=PX_PER_CM)
    camera = OnboardCamera(height_cm=70.0, resolution=(320, 240))
    model = OnboardCameraModel(camera.focal_px, camera.resolution, camera.height_cm)
    captures = iter(range(10_000))

    def capture_at(x: float, y: float):
        return render_onboard_view(state, appearance, camera, x, y,
                                   conditions=CaptureConditions.draw(garden.seed, 45,
                                                                     next(captures)),
                                   soil_px_per_cm=PX_PER_CM)

    return capture_at, Localiser(frame.image_bgr, (PX_PER_CM, PX_PER_CM), model)


def test_calibration_fits_and_inverts(tmp_path):
    truth = np.array([[0.05, 0.002, 12.0], [-0.001, 0.049, 30.0]])
    mm = [(0, 0), (2700, 0), (0, 1200), (2700, 1200), (1300, 600)]
    px = [tuple(truth @ np.array([x, y, 1.0])) for x, y in mm]
    cal = OverheadCalibration.fit(mm, px)
    assert cal.residual_px(mm, px) < 1e-9
    assert cal.to_mm(*cal.to_px(500, 700)) == pytest.approx((500, 700))
    cal.save(tmp_path / "cal.json")
    assert OverheadCalibration.load(tmp_path / "cal.json") == cal
    with pytest.raises(ValueError, match="collinear"):
        OverheadCalibration.fit([(0, 0), (1, 1), (2, 2)], [(0, 0), (1, 1), (2, 2)])


def test_localises_within_a_centimetre(scene):
    frame, camera, localiser = scene
    for x, y, off in ((50, 60, (5, -3)), (100, 90, (-8, 4)), (75, 40, (0, 0))):
        view = render_onboard(frame, camera, x, y)
        loc = localiser.localise(view.image_bgr, (x + off[0], y + off[1]))
        assert math.dist(loc.center_cm, (x, y)) < 1.0
        assert loc.score > 0.5


def test_localises_its_own_view_of_an_unseen_garden(held_out_scene):
    """The capture is drawn from the camera's pose under its own light, not warped from the
    overhead image it is placed in."""
    capture_at, localiser = held_out_scene
    for x, y, off in ((50, 60, (5, -3)), (100, 90, (-4, 4)), (75, 40, (0, 2)),
                      (60, 110, (3, 3))):
        view = capture_at(x, y)
        loc = localiser.localise(view.image_bgr, (x + off[0], y + off[1]))
        assert math.dist(loc.center_cm, view.center_cm) < 1.0  # where the camera truly is


def test_servo_loop_brings_the_tool_within_a_centimetre_on_an_unseen_garden(held_out_scene):
    capture_at, localiser = held_out_scene
    bias = (-4.0, 3.0)
    moves = []

    async def move(cmd):
        moves.append(cmd)

    async def capture():
        x, y = moves[-1]
        return capture_at(x + bias[0], y + bias[1]).image_bgr

    for target in ((55.0, 70.0), (95.0, 45.0)):
        moves.clear()
        result = asyncio.run(servo_to(target, target, move, capture, localiser.localise))
        tool = (moves[-1][0] + bias[0], moves[-1][1] + bias[1])
        assert result.converged and math.dist(tool, target) <= 1.0


def test_a_featureless_or_foreign_image_is_a_failure_not_a_position(scene):
    _, _, localiser = scene
    with pytest.raises(LocalisationFailed, match="featureless"):
        localiser.localise(np.full((240, 320, 3), 128, np.uint8), (50, 50))
    noise = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    with pytest.raises(LocalisationFailed, match="below"):
        localiser.localise(noise, (50, 50))


def test_servo_loop_corrects_a_gantry_bias_in_steps_of_at_most_4_cm(scene):
    frame, camera, localiser = scene
    bias = (5.0, -3.0)
    moves = []

    async def move(cmd):
        moves.append(cmd)

    async def capture():
        x, y = moves[-1]
        return render_onboard(frame, camera, x + bias[0], y + bias[1]).image_bgr

    target = (70.0, 80.0)
    result = asyncio.run(servo_to(target, target, move, capture, localiser.localise))
    assert result.converged and result.iterations <= 6
    final = (moves[-1][0] + bias[0], moves[-1][1] + bias[1])
    assert math.dist(final, target) <= 1.0
    for a, b in itertools.pairwise(moves):
        assert math.dist(a, b) <= 4.0 + 1e-9


def test_servo_loop_reports_failure(scene):
    async def move(cmd):
        pass

    async def capture():
        return np.zeros((240, 320, 3), np.uint8)

    _, _, localiser = scene
    result = asyncio.run(servo_to((50, 50), (50, 50), move, capture, localiser.localise))
    assert not result.converged and "localisation failed" in result.reason

    def drifting(image, expected):  # always 10 cm off: never converges
        from edge.perception.servo import Localisation
        return Localisation((expected[0] - 10, expected[1]), 0.0, 0.9)

    async def any_image():
        return np.ones((8, 8, 3), np.uint8)

    result = asyncio.run(servo_to((50, 50), (50, 50), move, any_image, drifting,
                                  ServoConfig(max_iterations=3)))
    assert not result.converged and result.iterations == 3
    assert "after 3 iterations" in result.reason


def test_cut_check(scene):
    import dataclasses

    frame, camera, _ = scene
    pid = max(frame.disks, key=lambda p: frame.disks[p].radius_cm)
    x, y = frame.disks[pid].center_cm
    before = render_onboard(frame, camera, x, y, parallax=False).image_bgr[80:160, 120:200]
    assert not check_cut(before, before.copy()).leaf_gone
    relit = render_onboard(frame, camera, x + 0.1, y, parallax=False).image_bgr[80:160, 120:200]
    assert not check_cut(before, relit).leaf_gone  # the same leaf a millimetre off
    bare = dataclasses.replace(frame, image_bgr=frame.background_bgr)  # the leaves cut away
    after = render_onboard(bare, camera, x, y, parallax=False).image_bgr[80:160, 120:200]
    assert check_cut(before, after).leaf_gone
    with pytest.raises(ValueError):
        check_cut(before, after[:10])


def test_a_step_the_gantry_refuses_ends_the_run_as_a_failure():
    from edge.perception.servo import Localisation, StepRefused

    moves = []

    async def move(cmd):
        if cmd[1] > 150.0:
            raise StepRefused(f"point {cmd} is outside the bed")
        moves.append(cmd)

    async def capture():
        return np.ones((8, 8, 3), np.uint8)

    def far_below(image, expected):  # the camera seems 3 cm short of the edge target
        return Localisation((expected[0], expected[1] - 3.0), 0.0, 0.9)

    result = asyncio.run(servo_to((50.0, 149.0), (50.0, 149.0), move, capture, far_below))
    assert not result.converged and result.reason.startswith("step refused: point")
    assert moves == [(50.0, 149.0)]  # the gantry stayed where it was
    with_refused_start = asyncio.run(servo_to((50.0, 151.0), (50.0, 151.0), move, capture,
                                              far_below))
    assert not with_refused_start.converged and with_refused_start.iterations == 0
