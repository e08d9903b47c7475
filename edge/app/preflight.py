"""What `polyprune run` would stop at, found without opening any hardware: the checks of
`polyprune check-config` (and of `run` before it starts anything).

    problems, notes = preflight(config, base_dir)

`problems` make `run` fail (a placement file that does not parse, a model that is missing
or does not match its card, a camera or port that cannot be right); `notes` are things to
look at that do not stop it (a serial device that is not there now, a data folder that
does not exist yet, what is still to be commissioned).
"""

from __future__ import annotations

import os
import urllib.parse
from pathlib import Path

from drivers.farmbot.link import port_path
from edge.app.commissioning import missing_measurements
from edge.app.config import AppConfig
from edge.errors import UserError
from edge.garden.state import PLACEMENTS, Placement, load_placement
from edge.garden.types import load_parameter_set
from edge.perception.model_card import ModelError


def resolve_placement(config: AppConfig, base_dir: Path | None) -> Placement:
    """The garden's placement: a packaged name, or a file (relative to the config's folder)."""
    name = config.garden.placement
    if name in PLACEMENTS:
        return load_placement(name)
    path = Path(name)
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    return load_placement(path)


def model_path(path: Path, base_dir: Path | None) -> Path:
    """A model path from the configuration: relative ones are relative to its folder."""
    return path if path.is_absolute() or base_dir is None else base_dir / path


def camera_problem(spec: str, key: str) -> str | None:
    """What is wrong with camera `spec` (at configuration key `key`), None when it can work."""
    if spec.startswith(("http://", "https://")):
        parsed = urllib.parse.urlparse(spec)
        return None if parsed.netloc else f"{key}: {spec!r} has no host"
    if spec.startswith("dir:"):
        folder = Path(spec[len("dir:"):])
        if not folder.is_dir():
            return f"{key}: the folder {folder} does not exist"
        if not os.access(folder, os.R_OK | os.X_OK):
            return f"{key}: the folder {folder} cannot be read"
        return None
    if spec.startswith("opencv:"):
        device = spec[len("opencv:"):]
        if device.isdigit():
            return None
        return None if Path(device).exists() else f"{key}: the video device {device} does " \
                                                  "not exist"
    return None


def preflight(config: AppConfig, base_dir: Path | None) -> tuple[list[str], list[str]]:
    """(problems, notes) of `config` (see the module docstring)."""
    problems: list[str] = []
    notes: list[str] = []
    try:
        resolve_placement(config, base_dir)
    except UserError as exc:
        problems.append(f"garden.placement: {exc}")
    try:
        load_parameter_set(config.garden.parameters)
    except UserError as exc:
        problems.append(f"garden.parameters: {exc}")
    perception = config.perception
    if perception.segmentation == "onnx":
        from edge.perception.segmentation import SegmentationModel

        try:
            SegmentationModel.load(model_path(perception.model, base_dir))
        except (ModelError, OSError) as exc:
            problems.append(f"perception.model: {exc}")
    if perception.prune_points == "model":
        from edge.perception.prunepoints import PrunePointModel

        try:
            PrunePointModel.load(model_path(perception.prune_point_model, base_dir))
        except (ModelError, OSError) as exc:
            problems.append(f"perception.prune_point_model: {exc}")
    for spec, key in ((config.camera.source, "camera.source"),
                      (perception.onboard_camera if perception.servo else "twin",
                       "perception.onboard_camera")):
        problem = camera_problem(spec, key)
        if problem is not None:
            problems.append(problem)
    if config.hardware.farmbot != "emulator":
        try:
            device = port_path(config.hardware.farmbot)
        except ValueError as exc:
            problems.append(f"hardware.farmbot: {exc}")
        else:
            if not device.startswith("/"):
                problems.append(f"hardware.farmbot: {device!r} is not an absolute device path")
            elif not os.path.exists(device):
                notes.append(f"hardware.farmbot: {device} does not exist now (is the FarmBot "
                             "plugged in?)")
    data_dir = config.service.data_dir
    if not data_dir.is_dir():
        parent = next((p for p in data_dir.parents if p.exists()), None)
        if parent is None or not os.access(parent, os.W_OK):
            notes.append(f"service.data_dir: {data_dir} does not exist, and this user could "
                         f"not create it")
        else:
            notes.append(f"service.data_dir: {data_dir} does not exist yet (run creates it)")
    for item in missing_measurements(config):
        notes.append(f"not commissioned: {item}")
    return problems, notes
