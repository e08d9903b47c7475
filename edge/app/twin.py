"""The digital twin's parts of the service, built only when the configuration names the twin
camera: the simulated garden, its overhead camera (which grows the garden to the capture's
day first), the on-board camera over the gantry's head, and the world for the demo."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from drivers.camera import CameraError, TwinSource
from drivers.sim import OnboardCamera, twin_looks_seed
from drivers.sim.world import GardenWorld
from edge.app.clock import Clock
from edge.app.config import AppConfig, PerceptionConfig
from edge.app.hardware import Hardware, Machinery
from edge.app.schedule import GardenSchedule
from edge.garden.state import Placement
from edge.garden.types import ParameterSet


def twin_world(config: AppConfig, placement: Placement, params: ParameterSet,
               clock: Clock) -> GardenWorld:
    """The simulated garden, grown by the protocol until the day before the service takes it
    over; with the firmware emulator, the tools water and cut it through the wire. Its looks
    come from the twin's reserved seeds, which no model was trained on."""
    world = GardenWorld(placement, params, seed=config.garden.cycle,
                        looks_seed=twin_looks_seed(config.garden.cycle),
                        px_per_cm=config.camera.twin_px_per_cm,
                        watering="tools" if config.hardware.farmbot == "emulator"
                        else "protocol",
                        cut_models=config.twin.cut_models())
    started = GardenSchedule(config.garden, config.schedule).day_of(clock.now())
    world.grow_to(max(0, started - 1))
    return world


def twin_overhead_camera(world: GardenWorld, schedule: GardenSchedule,
                         clock: Clock) -> TwinSource:
    """The overhead camera of `world`: each capture first grows the garden to the day it is
    taken on (in the camera's thread)."""

    def shoot() -> tuple[np.ndarray, np.ndarray | None]:
        world.advance_to(schedule.day_of(clock.now()))
        return world.render()

    return TwinSource(shoot, now=clock.now)


def twin_onboard_camera(world: GardenWorld, perception: PerceptionConfig,
                        head_cm: Callable[[], tuple[float, float] | None],
                        clock: Clock) -> TwinSource:
    """The gantry's on-board camera over `world`, where `head_cm()` says the head is."""
    camera = OnboardCamera(perception.onboard_fov_deg,
                           (perception.onboard_width_px, perception.onboard_height_px),
                           perception.onboard_camera_height_cm)

    def view() -> tuple[Any, None]:
        head = head_cm()
        if head is None:
            raise CameraError("twin on-board: the gantry position is unknown")
        return world.onboard(camera, *head), None

    return TwinSource(view, now=clock.now, encode=False)


def world_of(machinery: Machinery) -> GardenWorld | None:
    """The simulated garden behind the machinery (the demo's truth), None without one."""
    return machinery.world if isinstance(machinery, Hardware) else None
