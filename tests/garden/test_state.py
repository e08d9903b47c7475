"""Seed placements: loading, saving and validation errors."""

import json

import pytest

from edge.errors import UserError
from edge.garden.state import Disk, GardenState, Stage, load_placement, save_placement


def test_packaged_placements_have_the_papers_plants():
    p20 = load_placement("paper-20")
    assert len(p20.plants) == 20 and len(p20.type_names) == 10
    p16 = load_placement("paper-16")
    assert len(p16.plants) == 16 and len(p16.type_names) == 8
    assert "sorrel" not in p16.type_names and "arugula" not in p16.type_names


def test_round_trip(tmp_path):
    p = load_placement("paper-20")
    save_placement(p, tmp_path / "p.json")
    assert load_placement(tmp_path / "p.json") == p


def _write(tmp_path, plants, bed=None):
    doc = {"bed": bed or {"width_cm": 150, "height_cm": 150}, "plants": plants}
    path = tmp_path / "p.json"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize(
    ("plants", "message"),
    [
        ([{"type": "tomato", "x_cm": 10, "y_cm": 10}], "unknown type 'tomato'"),
        ([{"type": "kale", "x_cm": 160, "y_cm": 10}], "outside the 150 x 150 cm bed"),
        ([{"id": "a", "type": "kale", "x_cm": 10, "y_cm": 10},
          {"id": "b", "type": "sorrel", "x_cm": 10.2, "y_cm": 10}], "'a' and 'b' are on one spot"),
        ([{"type": "kale", "y_cm": 10}], "has no 'x_cm'"),
        ([], "no plants"),
    ],
)
def test_bad_placements_name_the_problem(tmp_path, plants, message):
    with pytest.raises(UserError, match=message):
        load_placement(_write(tmp_path, plants))


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(UserError, match="cannot read placement file"):
        load_placement(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(UserError, match="not valid JSON"):
        load_placement(bad)


def test_garden_state_round_trip_and_completeness():
    p = load_placement("paper-16")
    s = GardenState.initial(p)
    assert GardenState.from_dict(s.to_dict()) == s
    with pytest.raises(ValueError, match="every plant"):
        GardenState(1, p, {"kale_1": Disk((1, 1), 1)}, {"kale_1": Stage.GROWTH})
