"""`polyprune run`: the garden service, from a configuration to a running GardenApp.

Start-up order: the checks that need nothing opened (`preflight.startup_problems`: data
folder, journal, TLS files, cameras, the FarmBot's port), journal, models, camera, hardware
(link up, homed, tools prepared), the app (MQTT, missed days recorded, idle), then `READY=1`
to systemd. The loop's health task sends `WATCHDOG=1` while the loop and the worker are
healthy. SIGTERM / SIGINT stop it safely: `STOPPING=1`, the action cancelled (tools made
safe), blades off, water off, tools stowed, `offline` published, the journal closed; the
exit status is 0. What the checks refuse (a damaged journal, a data folder that cannot be
written, a missing port, ...) raises UserError before any hardware is opened: one line
each, exit 2, which systemd does not restart (`RestartPreventExitStatus=2`). A failure to
bring the hardware up exits 1 (systemd restarts the service: `Restart=on-failure`).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
import os
import signal
import socket
import sqlite3
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from drivers.camera import CameraSource, open_camera
from edge.app.app import GardenApp
from edge.app.clock import Clock, WallClock
from edge.app.commissioning import UncommissionedMachinery, missing_measurements
from edge.app.config import AppConfig
from edge.app.estimator import EstimationError, TrackingEstimator
from edge.app.hardware import Hardware
from edge.app.journal import Journal
from edge.app.journal_check import what_to_do
from edge.app.preflight import model_path, resolve_placement, startup_problems
from edge.app.schedule import GardenSchedule
from edge.errors import UserError
from edge.garden.types import ParameterSet, load_parameter_set
from edge.perception.model_card import ModelError
from edge.perception.prunepoints import PrunePointModel
from edge.perception.servo import OnboardCameraModel

log = logging.getLogger(__name__)


def sd_notify(text: str, environ: Mapping[str, str] | None = None) -> bool:
    """Send `text` (e.g. "READY=1") to systemd's $NOTIFY_SOCKET; False when there is none.

    A socket name starting with '@' is in the abstract namespace.
    """
    address = (environ or os.environ).get("NOTIFY_SOCKET")
    if not address:
        return False
    if address.startswith("@"):
        address = "\0" + address[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
            sock.connect(address)
            sock.sendall(text.encode())
    except OSError as exc:
        log.warning("sd_notify %s failed: %s", text, exc)
        return False
    return True


def open_journal(config: AppConfig, config_file: Path | None = None) -> Journal:
    """The data folder (created if need be) and the journal, opened for writing; UserError
    naming the key when either cannot be (startup_problems has looked at them already)."""
    try:
        config.service.data_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"service.data_dir: {config.service.data_dir} cannot be created "
                        f"({exc.strerror or exc})") from None
    try:
        return Journal(config.journal_path)
    except (sqlite3.DatabaseError, OSError) as exc:
        raise UserError(f"service.journal: {config.journal_path} cannot be opened ({exc}): "
                        f"{what_to_do(config_file)}") from None


async def build_app(config: AppConfig, *, clock: Clock | None = None,
                    base_dir: Path | None = None, link_overrides: Mapping[str, Any] | None = None,
                    pin_factory: Any = None, config_file: Path | None = None) -> GardenApp:
    """Everything the configuration names, started; the app not yet started.

    First the checks that open nothing (UserError, one line per problem, before any camera
    or hardware is opened); `config_file` is named in what to do about a refused journal.
    This is where the hardware is chosen: a FarmBot (or the firmware emulator), or, on a
    machine not commissioned, machinery that opens nothing; and, only when the camera is
    the twin's, the simulated garden (`edge.app.twin`, the one import of drivers.sim).
    """
    clock = clock or WallClock()
    problems = startup_problems(config, config_file)
    if problems:
        raise UserError("\n".join(problems))
    placement = resolve_placement(config, base_dir)
    params: ParameterSet = load_parameter_set(config.garden.parameters)
    journal = open_journal(config, config_file)
    hardware: Hardware | None = None
    missing = missing_measurements(config)
    schedule = GardenSchedule(config.garden, config.schedule)
    try:
        world = None
        if config.camera.source == "twin":
            from edge.app import twin

            world = twin.twin_world(config, placement, params, clock)
            camera: CameraSource = twin.twin_overhead_camera(world, schedule, clock)
        else:
            auth = None
            if config.camera.username is not None:
                auth = (config.camera.username, config.camera.password or "")
            camera = open_camera(config.camera.source, timeout_s=config.camera.timeout_s,
                                 max_age_s=config.camera.max_age_s, auth=auth, now=clock.now)
        try:
            estimator = TrackingEstimator(
                placement, params, segmentation=config.perception.segmentation,
                tracker=config.perception.tracker,
                model_path=model_path(config.perception.model, base_dir),
                px_per_cm=config.camera.px_per_cm, flip_tta=config.perception.flip_tta)
            prune_model = None
            if config.perception.prune_points == "model":
                prune_model = PrunePointModel.load(
                    model_path(config.perception.prune_point_model, base_dir))
        except (EstimationError, ModelError, OSError) as exc:
            raise UserError(f"perception: {exc}") from None
        hardware = Hardware(config, link_overrides=link_overrides, pin_factory=pin_factory,
                            world=world)
        onboard, onboard_model = None, None
        perception = config.perception
        if perception.servo:
            resolution = (perception.onboard_width_px, perception.onboard_height_px)
            onboard_model = OnboardCameraModel.from_fov(
                perception.onboard_fov_deg, resolution, perception.onboard_camera_height_cm)
            if perception.onboard_camera == "twin":
                from edge.app import twin

                assert world is not None
                head = functools.partial(hardware.head_cm, config.garden.half)
                onboard = twin.twin_onboard_camera(world, perception, head, clock)
            else:
                onboard = open_camera(perception.onboard_camera, now=clock.now)
        machinery: Hardware | UncommissionedMachinery = hardware
        if missing:
            # a real machine with placeholder coordinates: neither the FarmBot nor the tools
            # are opened, so nothing can move or home until it is commissioned
            machinery = UncommissionedMachinery(missing)
        else:
            await hardware.start()
        return GardenApp(config, clock=clock, machinery=machinery, camera=camera,
                         estimator=estimator, journal=journal, placement=placement,
                         params=params, prune_model=prune_model, onboard=onboard,
                         onboard_model=onboard_model, notify=sd_notify,
                         missing_measurements=missing)
    except BaseException:
        if hardware is not None:
            with contextlib.suppress(Exception):
                await hardware.close()
        journal.close()
        raise


async def run_service(config: AppConfig, *, clock: Clock | None = None,
                      base_dir: Path | None = None,
                      link_overrides: Mapping[str, Any] | None = None,
                      config_file: Path | None = None) -> int:
    """Run until SIGTERM / SIGINT; the exit status (UserError for a configuration the
    start-up checks refuse)."""
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    try:
        try:
            app = await build_app(config, clock=clock, base_dir=base_dir,
                                  link_overrides=link_overrides, config_file=config_file)
        except UserError as exc:
            sd_notify(f"STATUS=refused to start: {str(exc).splitlines()[0]}")
            raise
        except Exception as exc:
            log.critical("the hardware did not come up: %s", exc, exc_info=True)
            sd_notify(f"STATUS=hardware failed: {exc}")
            return 1
        await app.start()
        sd_notify("READY=1")
        sd_notify(f"STATUS=garden {config.garden.id}: {app.machine.state}")
        log.info("polyprune is running for garden %s", config.garden.id)
        await stop.wait()
        sd_notify("STOPPING=1")
        log.info("stopping: making everything safe")
        await app.stop("SIGTERM / SIGINT")
        return 0
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.remove_signal_handler(sig)
