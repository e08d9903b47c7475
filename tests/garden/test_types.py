"""Parameter sets and plant types read from their JSON files, and their errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from edge.errors import UserError
from edge.garden.types import (
    DATA,
    PARAMETER_SETS,
    load_parameter_set,
    parameter_set_json,
    plant_catalog,
)


@pytest.mark.parametrize("name", PARAMETER_SETS)
def test_packaged_sets_round_trip_to_their_files(name: str) -> None:
    params = load_parameter_set(name)
    on_disk = json.loads((DATA / f"params_{name}.json").read_text())
    assert json.loads(parameter_set_json(params)) == on_disk
    assert isinstance(params.constants.light_weights, tuple)
    assert isinstance(params.water.stress_days_to_death, int)


def test_catalog_gives_label_ids_in_file_order() -> None:
    catalog = plant_catalog()
    assert catalog.label_id(catalog.names[0]) == 1
    assert all(len(t.label_rgb) == 3 for t in catalog.types)
    with pytest.raises(UserError, match="unknown plant type 'cactus'"):
        catalog.get("cactus")


def edited(tmp_path: Path, edit) -> str:
    doc = json.loads((DATA / "params_calibrated.json").read_text())
    edit(doc)
    path = tmp_path / "params.json"
    path.write_text(json.dumps(doc))
    return str(path)


@pytest.mark.parametrize(("edit", "message"), [
    (lambda d: d["constants"].update(k1=1.5), r"constants\.k1: must be < 1, got 1\.5"),
    (lambda d: d["constants"].update(c2="three"), r"constants\.c2: must be a number"),
    (lambda d: d["water"].update(stress_days_to_death=2.5),
     r"water\.stress_days_to_death: must be a whole number"),
    (lambda d: d["types"]["kale"].update(c1=[0.1, -1]),
     r"types\.kale\.c1: every value must be >= 0"),
    (lambda d: d["types"]["kale"].update(c1=[0.1]), r"types\.kale\.c1: must hold 2 values"),
    (lambda d: d.update(mechanics="magic"), r"mechanics: must be one of 'polyprune'"),
    (lambda d: d["water"].update(soil_depth=3), r"water\.soil_depth: unknown field"),
    (lambda d: d["water"].pop("max_vwc"), r"water\.max_vwc: missing"),
    (lambda d: d.update(water=[]), r"water: must be an object, got list"),
    (lambda d: d["types"].pop("sorrel"), r"no growth parameters for sorrel"),
])
def test_a_wrong_field_is_named_with_the_file(tmp_path: Path, edit, message: str) -> None:
    path = edited(tmp_path, edit)
    with pytest.raises(UserError, match=message) as caught:
        load_parameter_set(path)
    assert str(caught.value).startswith(path)


def test_a_file_that_is_not_json_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "params.json"
    path.write_text("{ not json")
    with pytest.raises(UserError, match="not valid JSON"):
        load_parameter_set(str(path))
