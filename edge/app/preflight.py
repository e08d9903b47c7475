"""What `polyprune run` would stop at, found without opening any hardware: the checks of
`polyprune check-config`, and those `run` makes before it opens anything.

    problems = startup_problems(config, config_file)              run stops at these
    problems, notes = preflight(config, base_dir, config_file)    check-config: all of them

Each problem is one line that starts with the configuration key (`service.journal: ...`).
`startup_problems` are what `run` checks first, before the camera, the FarmBot or the tools
are opened: the data folder, the image archive and the journal (edge.app.journal_check),
the MQTT TLS files, the cameras, and the FarmBot's port when the machine is commissioned
(a machine not commissioned never opens it). `preflight` adds the placement, the parameter
set and the model files (which `run` loads later, still before any hardware). `notes` are
things to look at that do not stop it (a serial device that is not there now on a machine
not commissioned, a data folder that does not exist yet, what is still to be commissioned).
"""

from __future__ import annotations

import os
import pwd
import ssl
import stat
import urllib.parse
from pathlib import Path

from drivers.farmbot.link import port_path
from edge.app.commissioning import missing_measurements
from edge.app.config import AppConfig
from edge.app.journal_check import journal_problem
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


def _user() -> str:
    """This process's user name (for "not writable by ...")."""
    try:
        return pwd.getpwuid(os.geteuid()).pw_name
    except KeyError:
        return f"uid {os.geteuid()}"


def folder_problem(folder: Path, key: str) -> str | None:
    """What stops the service from writing into `folder` (configuration key `key`), None
    when it can (a folder that does not exist yet can be created)."""
    if folder.exists():
        if not folder.is_dir():
            return f"{key}: {folder} is a file, not a folder"
        if not os.access(folder, os.W_OK | os.X_OK):
            return f"{key}: the folder {folder} is not writable by this user ({_user()})"
        return None
    parent = next((p for p in folder.parents if p.exists()), None)
    if parent is None or not parent.is_dir():
        return f"{key}: {folder} cannot be created ({parent} is a file, not a folder)"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"{key}: {folder} does not exist, and this user ({_user()}) cannot create it " \
               f"in {parent}"
    return None


def storage_problems(config: AppConfig) -> list[str]:
    """The data folder, the journal's file and folder and the image archive: each must be
    a folder (or a file) this user can write, or one it can create."""
    data_dir = config.service.data_dir
    data_problem = folder_problem(data_dir, "service.data_dir")
    problems = [data_problem]

    def beyond(path: Path) -> bool:  # not already named by a data folder that is wrong
        return data_problem is None or not path.is_relative_to(data_dir)

    journal = config.journal_path
    if journal.parent != data_dir and beyond(journal):
        problems.append(folder_problem(journal.parent, "service.journal"))
    if journal.is_dir():
        problems.append(f"service.journal: {journal} is a folder, not the journal file")
    elif journal.exists() and not os.access(journal, os.R_OK | os.W_OK):
        problems.append(f"service.journal: {journal} is not writable by this user "
                        f"({_user()})")
    archive = config.data_path(config.camera.archive_dir)
    if archive != data_dir and beyond(archive):
        problems.append(folder_problem(archive, "camera.archive_dir"))
    return [p for p in problems if p is not None]


def _readable_file(path: Path, key: str) -> str | None:
    """What stops `path` (configuration key `key`) from being read as a file."""
    if not path.exists():
        return f"{key}: {path} does not exist"
    if not path.is_file():
        return f"{key}: {path} is not a file"
    if not os.access(path, os.R_OK):
        return f"{key}: {path} cannot be read by this user ({_user()})"
    return None


def tls_problems(config: AppConfig) -> list[str]:
    """The MQTT TLS files (mqtt.tls.*): there, readable, and loadable as a CA bundle and a
    certificate with its (unencrypted) key; none when MQTT or TLS is off."""
    tls = config.mqtt.tls
    if not config.mqtt.enabled or tls is None:
        return []
    files = (("mqtt.tls.ca_file", tls.ca_file), ("mqtt.tls.cert_file", tls.cert_file),
             ("mqtt.tls.key_file", tls.key_file))
    problems = [p for key, path in files if path is not None
                and (p := _readable_file(path, key)) is not None]
    if problems:
        return problems
    context = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    if tls.ca_file is not None:
        try:
            context.load_verify_locations(cafile=str(tls.ca_file))
        except ssl.SSLError as exc:
            problems.append(f"mqtt.tls.ca_file: {tls.ca_file} holds no certificate that "
                            f"loads ({exc.reason or exc})")
    if tls.cert_file is not None and tls.key_file is not None:
        try:
            context.load_cert_chain(str(tls.cert_file), str(tls.key_file),
                                    password=lambda: b"")
        except ssl.SSLError as exc:
            problems.append(f"mqtt.tls.cert_file: {tls.cert_file} with mqtt.tls.key_file "
                            f"{tls.key_file} do not load as a certificate and its key "
                            f"({exc.reason or exc}; the key must not need a password)")
    return problems


def port_problem(config: AppConfig, opened: bool) -> tuple[str | None, str | None]:
    """(problem, note) of hardware.farmbot. `opened`: whether run opens the port (the
    machine is commissioned); if it does, a device that is not there is a problem."""
    if config.hardware.farmbot == "emulator":
        return None, None
    try:
        device = port_path(config.hardware.farmbot)
    except ValueError as exc:
        return f"hardware.farmbot: {exc}", None
    if not device.startswith("/"):
        return f"hardware.farmbot: {device!r} is not an absolute device path", None
    if not os.path.exists(device):
        if not opened:
            return None, f"hardware.farmbot: {device} does not exist now (is the FarmBot " \
                         "plugged in?)"
        return f"hardware.farmbot: {device} does not exist (is the FarmBot plugged in, " \
               "and is this its port?)", None
    if opened and not stat.S_ISCHR(os.stat(device).st_mode):
        return f"hardware.farmbot: {device} is not a serial device", None
    if opened and not os.access(device, os.R_OK | os.W_OK):
        return f"hardware.farmbot: this user ({_user()}) cannot open {device} (the service " \
               "user needs the dialout group)", None
    return None, None


def camera_problems(config: AppConfig) -> list[str]:
    """camera.source, and perception.onboard_camera when servoing uses it."""
    perception = config.perception
    specs = ((config.camera.source, "camera.source"),
             (perception.onboard_camera if perception.servo else "twin",
              "perception.onboard_camera"))
    return [p for spec, key in specs if (p := camera_problem(spec, key)) is not None]


def startup_problems(config: AppConfig, config_file: Path | str | None = None) -> list[str]:
    """What `run` refuses to start with, checked before anything is opened (see the module
    docstring); `config_file` is named in what to do about a refused journal."""
    problems = storage_problems(config)
    if not problems:
        try:
            journal = journal_problem(config, config_file)
        except OSError as exc:
            journal = f"service.journal: {config.journal_path} cannot be read " \
                      f"({exc.strerror or exc})"
        problems += [journal] if journal is not None else []
    problems += tls_problems(config)
    problems += camera_problems(config)
    port, _ = port_problem(config, opened=not missing_measurements(config))
    problems += [port] if port is not None else []
    return problems


def preflight(config: AppConfig, base_dir: Path | None,
              config_file: Path | str | None = None) -> tuple[list[str], list[str]]:
    """(problems, notes) of `config` (see the module docstring)."""
    problems = startup_problems(config, config_file)
    notes: list[str] = []
    try:
        resolve_placement(config, base_dir)
    except UserError as exc:
        problems.append(f"garden.placement: {exc}")
    try:
        load_parameter_set(config.garden.parameters)
    except UserError as exc:
        problems.append(f"garden.parameters: {exc}")
    problems += model_problems(config, base_dir)
    missing = missing_measurements(config)
    _, port_note = port_problem(config, opened=not missing)
    notes += [port_note] if port_note is not None else []
    if not config.service.data_dir.is_dir() and \
            folder_problem(config.service.data_dir, "service.data_dir") is None:
        notes.append(f"service.data_dir: {config.service.data_dir} does not exist yet (run "
                     "creates it)")
    notes += [f"not commissioned: {item}" for item in missing]
    return problems, notes


def model_problems(config: AppConfig, base_dir: Path | None) -> list[str]:
    """The segmentation and prune-point models the configuration uses, against their cards."""
    problems: list[str] = []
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
    return problems
