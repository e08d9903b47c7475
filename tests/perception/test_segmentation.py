"""Segmentation inference with the shipped ONNX model: tiling, prior, checks of model files."""

import json
import shutil

import numpy as np
import pytest

from drivers.sim import GardenAppearance, render_overhead
from edge.garden.sim import GardenSimulator
from edge.garden.state import load_placement
from edge.garden.types import load_parameter_set, plant_catalog
from edge.perception.model_card import ModelError
from edge.perception.prior import LocationPrior, PriorDisk
from edge.perception.segmentation import DEFAULT_MODEL, SegmentationModel
from tools.eval_segmentation import iou_per_class


@pytest.fixture(scope="module")
def model():
    return SegmentationModel.load(DEFAULT_MODEL)


@pytest.fixture(scope="module")
def garden():
    sim = GardenSimulator(load_placement("paper-20"), load_parameter_set("calibrated"), 3)
    sim.run(35)
    frame = render_overhead(sim.state(), GardenAppearance(3), day=35, px_per_cm=5.8)
    return sim, frame


def test_segments_a_rendered_garden(model, garden):
    _, frame = garden
    seg = model.segment(frame.image_bgr, 5.8)
    assert seg.px_per_cm == pytest.approx((model.card.px_per_cm,) * 2, rel=0.01)
    truth = seg.labels_at(frame.labels.shape)
    assert truth.shape == frame.labels.shape
    h, w = seg.labels.shape
    import cv2

    gt = cv2.resize(frame.labels, (w, h), interpolation=cv2.INTER_NEAREST)
    ious = iou_per_class(seg.labels, gt, model.n_classes)
    assert ious[0] > 0.8  # soil
    assert np.mean(list(ious.values())) > 0.6


def test_banded_tiles_equal_whole_image_blending(model):
    rng = np.random.default_rng(0)
    tile, overlap = model.card.tile_px, model.card.tile_overlap_px
    h, w = tile * 2 + 37, tile + 91  # several bands and columns, ragged edges
    chw = rng.normal(0, 1, (3, h, w)).astype(np.float32)
    labels = model._label_bands(chw, (1.0, 1.0), None, batch_tiles=3)
    # reference: every tile accumulated into one full-size array
    stride = tile - overlap
    xs = sorted({*range(0, w - tile + 1, stride), w - tile})
    ys = sorted({*range(0, h - tile + 1, stride), h - tile})
    acc = np.zeros((model.n_classes, h, w), np.float32)
    wsum = np.zeros((h, w), np.float32)
    for y in ys:
        for x in xs:
            out = model._run(chw[None, :, y:y + tile, x:x + tile].copy())[0]
            acc[:, y:y + tile, x:x + tile] += out * model._window
            wsum[y:y + tile, x:x + tile] += model._window
    np.testing.assert_array_equal(labels, (acc / wsum).argmax(0).astype(np.uint8))


def test_prior_factors_follow_the_paper():
    kale = plant_catalog().label_id("kale")
    prior = LocationPrior((PriorDisk(kale, (10.0, 10.0), 5.0),))
    o = prior.factors(11, (0, 20), 20, (1.0, 1.0))
    assert o.shape == (11, 20, 20)
    assert o[kale, 9, 9] == pytest.approx(5 * (2 - np.hypot(0.5, 0.5) / 5), rel=1e-5)
    assert o[kale, 10, 14] == pytest.approx(5 * (2 - np.hypot(4.5, 0.5) / 5), rel=1e-5)
    assert o[kale, 0, 0] == 1.0 and (o[0] == 1.0).all()
    # a band of rows gives the same values as the whole
    np.testing.assert_array_equal(prior.factors(11, (5, 12), 20, (1.0, 1.0)), o[:, 5:12])


def test_prior_from_state_covers_each_plant(garden):
    sim, _ = garden
    prior = LocationPrior.from_state(sim.state(), load_parameter_set("calibrated"))
    state = sim.state()
    for d in prior.disks:
        assert d.radius_cm >= 4.0
    alive = [p for p in state.plants if state.stages[p.id].value != "dead"]
    assert len(prior.disks) == len(alive)


def test_prior_changes_labels_towards_the_expected_type(model, garden):
    _, frame = garden
    plain = model.segment(frame.image_bgr, 5.8)
    kale = plant_catalog().label_id("kale")
    everywhere = LocationPrior((PriorDisk(kale, (75.0, 75.0), 300.0),), alpha=1000.0)
    forced = model.segment(frame.image_bgr, 5.8, everywhere)
    assert (forced.labels == kale).mean() > (plain.labels == kale).mean()


def _copy_model(tmp_path):
    onnx = tmp_path / "m.onnx"
    shutil.copy(DEFAULT_MODEL, onnx)
    shutil.copy(DEFAULT_MODEL.with_suffix(".json"), tmp_path / "m.json")
    return onnx, json.loads((tmp_path / "m.json").read_text())


def test_missing_corrupt_and_mismatched_models_are_refused(tmp_path):
    with pytest.raises(ModelError, match="cannot be read"):
        SegmentationModel.load(tmp_path / "none.onnx")
    onnx, card = _copy_model(tmp_path)
    onnx.write_bytes(b"not an onnx file")
    with pytest.raises(ModelError, match="not a loadable ONNX model"):
        SegmentationModel.load(onnx)
    onnx, card = _copy_model(tmp_path)
    (tmp_path / "m.json").write_text(json.dumps({**card, "classes": card["classes"][:-1]}))
    with pytest.raises(ModelError, match="lists classes"):
        SegmentationModel.load(onnx)
    (tmp_path / "m.json").write_text(json.dumps({**card, "onnx": {**card["onnx"],
                                                                   "input": "pixels"}}))
    with pytest.raises(ModelError, match="expects \\['pixels'\\]"):
        SegmentationModel.load(onnx)
    (tmp_path / "m.json").write_text("{")
    with pytest.raises(ModelError, match="model card"):
        SegmentationModel.load(onnx)


def test_bad_images_are_refused(model):
    with pytest.raises(ValueError, match="8-bit BGR image"):
        model.segment(np.zeros((100, 100), np.uint8), 5.8)
    with pytest.raises(ValueError, match="8-bit BGR image"):
        model.segment(None, 5.8)  # type: ignore[arg-type]


def test_flip_tta_averages_the_mirror_images_likelihoods() -> None:
    import numpy as np

    from edge.perception.segmentation import DEFAULT_MODEL, SegmentationModel

    plain = SegmentationModel.load(DEFAULT_MODEL)
    tta = SegmentationModel.load(DEFAULT_MODEL, flip_tta=True)
    rng = np.random.default_rng(0)
    tile = tta.card.tile_px
    batch = rng.normal(size=(2, 3, tile, tile)).astype(np.float32)
    mirrored = plain._run(np.ascontiguousarray(batch[..., ::-1]))[..., ::-1]
    expected = 0.5 * (plain._run(batch) + mirrored)
    assert np.allclose(tta._run(batch), expected, atol=1e-5)
    out = tta._run(batch)
    assert np.allclose(out.sum(axis=1), 1.0, atol=1e-4)  # still likelihoods


def test_likelihoods_come_from_the_logits_the_graph_gives(model) -> None:
    assert model.card.onnx.output_layout == "NCHW float32 logits"
    tile = np.random.default_rng(0).standard_normal((2, 3, 64, 64)).astype(np.float32)
    raw = model.session.run(None, {model.card.onnx.input: tile})[0]
    lik = model._run(tile)
    assert np.allclose(lik.sum(axis=1), 1.0, atol=1e-5)
    expected = np.exp(raw - raw.max(axis=1, keepdims=True))
    expected /= expected.sum(axis=1, keepdims=True)
    assert np.allclose(lik, expected, atol=1e-6)


def test_a_card_with_an_unknown_output_layout_is_refused(tmp_path) -> None:
    shutil.copy(DEFAULT_MODEL, tmp_path / "m.onnx")
    card = json.loads(DEFAULT_MODEL.with_suffix(".json").read_text())
    card["onnx"]["output_layout"] = "NHWC uint8"
    (tmp_path / "m.json").write_text(json.dumps(card))
    with pytest.raises(ModelError, match="output layout 'NHWC uint8'"):
        SegmentationModel.load(tmp_path / "m.onnx")


def test_the_int8_copy_labels_a_garden_as_the_fp32_model_does(model, garden) -> None:
    _, frame = garden
    int8 = SegmentationModel.load(DEFAULT_MODEL.with_name("segmentation_int8.onnx"))
    a = model.segment(frame.image_bgr, 5.8).labels
    b = int8.segment(frame.image_bgr, 5.8).labels
    assert (a == b).mean() > 0.97


def test_a_tile_the_graph_cannot_take_is_refused_with_its_size(tmp_path) -> None:
    onnx, card = _copy_model(tmp_path)
    multiple = card["onnx"]["side_multiple_px"]
    assert multiple > 1  # the shipped graph upsamples by constant factors
    (tmp_path / "m.json").write_text(json.dumps({**card, "tile_px": 5 * multiple + 8}))
    with pytest.raises(ModelError, match=f"multiples of {multiple} px"):
        SegmentationModel.load(onnx)
    # a card that does not say so: the warm-up tile fails, and the error names its size
    (tmp_path / "m.json").write_text(json.dumps({
        **card, "tile_px": 5 * multiple + 8, "onnx": {**card["onnx"], "side_multiple_px": 1}}))
    with pytest.raises(ModelError, match=f"cannot run a {5 * multiple + 8} px tile"):
        SegmentationModel.load(onnx)
