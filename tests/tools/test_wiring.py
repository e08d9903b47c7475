"""The wiring table: generated from a ToolsConfig, and the README's is the defaults'."""

from __future__ import annotations

import re
from pathlib import Path

from drivers.tools.config import ToolsConfig
from drivers.tools.wiring import wiring_rows, wiring_table_md

README = Path(__file__).resolve().parents[2] / "README.md"


def test_the_readme_table_is_the_defaults():
    block = re.search(r"<!-- wiring: polyprune hw wiring -->\n(.*?)\n<!-- /wiring -->",
                      README.read_text(), re.S)
    assert block is not None and block.group(1) == wiring_table_md(ToolsConfig())


def test_a_configuration_on_gpio_says_so():
    config = ToolsConfig.model_validate({"nozzle": {"valve": {"kind": "gpio", "pin": 17,
                                                              "active_high": False}},
                                         "shears": {"tilt": {"kind": "gpio", "pin": 12}}})
    rows = {r[0]: r for r in wiring_rows(config)}
    valve = rows["water valve (solenoid)"]
    assert valve[1] == "Pi GPIO BCM 17" and "active low" in valve[2] and "GPIO timer" in valve[3]
    assert rows["shears tilt servo"][1] == "Pi GPIO BCM 12"
    assert rows["rotary pruner motor (relay)"][1] == "FarmBot board pin 48"
