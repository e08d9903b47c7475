"""The shipped model cards say what the models are for, what limits them and what data
they saw, as the training tools write it."""

from __future__ import annotations

import json

import pytest

from edge.perception.model_card import MODELS_DIR
from edge.perception.prunepoints import PrunePointModel
from edge.perception.segmentation import SegmentationModel
from tools import card_text


@pytest.mark.parametrize(("name", "text"), [("segmentation", card_text.SEGMENTATION),
                                            ("segmentation_int8", card_text.SEGMENTATION),
                                            ("prunepoints", card_text.PRUNEPOINTS)])
def test_each_card_carries_use_limits_and_the_way_to_real_photos(name, text):
    card = json.loads((MODELS_DIR / f"{name}.json").read_text())
    for key in ("intended_use", "limitations", "real_photos"):
        assert card[key] == text[key], key
    assert any("render of the digital twin" in line for line in card["limitations"])


def test_the_cards_still_load_with_their_models():
    SegmentationModel.load(MODELS_DIR / "segmentation.onnx")
    PrunePointModel.load(MODELS_DIR / "prunepoints.onnx")
