"""Fixtures of the renderer tests (low resolution, so every test stays fast)."""

from __future__ import annotations

import pytest

from edge.garden.state import GardenState
from tests.sim.scenes import dense_garden


@pytest.fixture
def garden() -> GardenState:
    """The paper-20 placement grown dense (see tests.sim.scenes.dense_garden)."""
    return dense_garden()
