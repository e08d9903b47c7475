"""Whether the machine is commissioned: the values a first start on a real FarmBot needs
measured, and the stand-in machinery the service runs with until they are.

A fresh configuration holds placeholders of the right order for the bed-half origin, the
tool slots, the camera's calibration marks, the depth sensor's curve and the nozzle's flow.
Each is marked measured in the configuration once it was (`measured = true` on the bed
half and the slots, `calibration_measured` on the depth sensor, `flow_measured` on the
nozzle; the camera's `[camera.calibration]` table is its measurement). Until all are, the
service connects MQTT, reports `not-commissioned` with what is missing, and opens neither
the FarmBot nor the tools: nothing can move. The firmware emulator needs none of this: the
configuration is its machine.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence

from drivers.tools.records import IrrigationRecord, PruneRecord
from edge.app.config import AppConfig

log = logging.getLogger(__name__)

# the guided steps of `polyprune commission`, in their order
COMMISSION_STEPS = ("origin", "slots", "camera", "depth", "flow")


class NotCommissioned(RuntimeError):
    """Motion was asked of a machine that is not commissioned (the reason lists what is
    still to measure)."""


def missing_by_step(config: AppConfig) -> dict[str, list[str]]:
    """What is still to be measured, by the `polyprune commission` step that measures it
    (COMMISSION_STEPS; only steps with something missing), one line each naming the
    configuration key; empty when commissioned (or on the emulator)."""
    if config.hardware.farmbot == "emulator":
        return {}
    tools = config.tools
    half = config.garden.half
    found: dict[str, list[str]] = {step: [] for step in COMMISSION_STEPS}
    if not tools.halves[half].measured:
        found["origin"].append(f"tools.halves.{half}: the bed half's origin (origin_x_mm, "
                               "origin_y_mm; then measured = true)")
    if config.garden.tool == "rotary":
        for name, variant in sorted(tools.rotary.variants.items()):
            if not variant.slot.measured:
                found["slots"].append(f"tools.rotary.variants.{name}.slot: the tool slot "
                                      "(x_mm, y_mm, z_mm; then measured = true)")
    if tools.nozzle.slot is not None and not tools.nozzle.slot.measured:
        found["slots"].append("tools.nozzle.slot: the nozzle's tool slot (x_mm, y_mm, z_mm; "
                              "then measured = true)")
    if config.camera.source != "twin" and config.camera.calibration is None:
        found["camera"].append("camera.calibration: the calibration marks (gantry_mm and "
                               "overhead_px pairs)")
    if not tools.depth.calibration_measured:
        found["depth"].append("tools.depth.calibration: the depth sensor's curve (raw, cm "
                              "pairs; then calibration_measured = true)")
    if not tools.nozzle.flow_measured:
        found["flow"].append("tools.nozzle.flow_ml_per_s: the nozzle's flow (a dose into a "
                             "measuring cup; then flow_measured = true)")
    return {step: lines for step, lines in found.items() if lines}


def missing_measurements(config: AppConfig) -> list[str]:
    """What is still to be measured before the service may move the machine, one line
    each naming the configuration key; empty when commissioned (or on the emulator)."""
    return [line for lines in missing_by_step(config).values() for line in lines]


class UncommissionedMachinery:
    """The `Machinery` of a machine that is not commissioned: no port is open, nothing
    moves; every motion raises NotCommissioned naming what is missing."""

    def __init__(self, missing: Sequence[str]) -> None:
        self.missing = list(missing)

    def _refuse(self, what: str) -> NotCommissioned:
        return NotCommissioned(f"{what}: the machine is not commissioned; still to measure: "
                               + "; ".join(self.missing))

    async def prune(self, plant_center_cm: Sequence[float], point_cm: Sequence[float],
                    tool: str, *, half: str) -> PruneRecord:
        raise self._refuse("prune")

    async def irrigate(self, plants: Mapping[str, Sequence[float]], dose_ml: float, *,
                       half: str) -> IrrigationRecord:
        raise self._refuse("irrigate")

    def emergency_stop(self) -> None:
        log.warning("e-stop: the machine is not connected (not commissioned), nothing moves")

    async def unlock(self) -> None:
        raise self._refuse("unlock")

    def abort_motion(self) -> None:
        return None

    async def travel_over(self, point_cm: Sequence[float], *, half: str) -> None:
        raise self._refuse("travel")

    def head_cm(self, half: str) -> tuple[float, float] | None:
        return None

    def position_mm(self) -> tuple[float, float, float] | None:
        return None

    def tool_on_mount(self) -> str | None:
        return None

    async def name_tool(self, name: str | None) -> str | None:
        raise self._refuse("tool")

    def on_link_state(self, listener: Callable[[str], None]) -> None:
        return None

    async def close(self) -> None:
        return None
