"""Measured values written into a TOML file by line: the rest of the text stays."""

from __future__ import annotations

import tomllib

import pytest

from edge.app.config_edit import ConfigEditError, set_values, toml_value

TEXT = """\
# the grower's notes stay
[tools.depth]                 # pairs of this sensor
calibration = [
  [688, 10.0],   # near
  [199, 50.0],
]
calibration_measured = false  # set by commissioning
samples = 3

[tools.nozzle]
slot = { x_mm = 20.0, y_mm = 100.0, z_mm = -350.0, measured = false }  # rack slot 1
"""


def test_a_multi_line_value_is_replaced_and_comments_stay() -> None:
    edited = set_values(TEXT, ("tools", "depth"), {"calibration": [[600, 12.5], [300, 25.0]],
                                                   "calibration_measured": True})
    doc = tomllib.loads(edited)
    assert doc["tools"]["depth"] == {"calibration": [[600, 12.5], [300, 25.0]],
                                     "calibration_measured": True, "samples": 3}
    assert "# the grower's notes stay" in edited and "# pairs of this sensor" in edited
    # the comment keeps its column
    assert "calibration_measured = true   # set by commissioning" in edited
    assert "[688, 10.0]" not in edited


def test_an_inline_table_keeps_its_form_and_other_keys() -> None:
    edited = set_values(TEXT, ("tools", "nozzle", "slot"), {"x_mm": 21.5, "measured": True})
    assert ("slot = { x_mm = 21.5, y_mm = 100.0, z_mm = -350.0, measured = true }"
            "   # rack slot 1") in edited
    assert tomllib.loads(edited)["tools"]["nozzle"]["slot"]["y_mm"] == 100.0


def test_a_missing_key_joins_its_table_and_a_missing_table_its_parent() -> None:
    edited = set_values(TEXT, ("tools", "nozzle"), {"flow_measured": True})
    edited = set_values(edited, ("tools", "depth", "input"), {"kind": "firmware", "pin": 54})
    edited = set_values(edited, ("camera", "calibration"), {"gantry_mm": [[1.0, 2.0]]})
    doc = tomllib.loads(edited)
    assert doc["tools"]["nozzle"]["flow_measured"] is True
    assert doc["tools"]["depth"]["input"] == {"kind": "firmware", "pin": 54}
    assert doc["camera"]["calibration"]["gantry_mm"] == [[1.0, 2.0]]
    # the new sub-table follows its parent's lines, before the next table
    assert edited.index("[tools.depth.input]") < edited.index("[tools.nozzle]")


def test_a_file_with_dotted_keys_is_refused_with_what_to_write() -> None:
    text = "[tools]\ndepth.calibration_measured = false\n"
    with pytest.raises(ConfigEditError, match="calibration_measured = true there by hand"):
        set_values(text, ("tools", "depth"), {"calibration_measured": True})


def test_values_are_written_as_toml() -> None:
    assert toml_value(2.0) == "2.0" and toml_value(1e-7) == "1e-07"
    assert toml_value([[1, 2.5], ["a\"b", False]]) == '[[1, 2.5], ["a\\"b", false]]'
    with pytest.raises(ConfigEditError):
        toml_value(float("nan"))
