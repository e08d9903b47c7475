"""The service's configuration: one TOML file, validated by pydantic (`extra="forbid"`).

Longer than 400 lines because it is the schema of one file: each section is a small model,
and splitting them apart would scatter the keys a grower edits together.

Every number has a unit in its name and bounds; an error names the file and the key path
(`mqtt.port: Input should be less than or equal to 65535`). Secrets never need to be in the
file: the environment overrides them, and systemd credentials are read too:

    POLYPRUNE_MQTT_USERNAME, POLYPRUNE_MQTT_PASSWORD        (environment)
    $CREDENTIALS_DIRECTORY/mqtt_password                    (systemd LoadCredential=)
    POLYPRUNE_CAMERA_PASSWORD                               (HTTP camera basic auth)

Relative paths (journal, image archive, model) are relative to `service.data_dir`.
See `deploy/config.example.toml` for every section with its defaults.
"""

from __future__ import annotations

import datetime as dt
import os
import re
import tomllib
import zoneinfo
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from drivers.farmbot import params as P
from drivers.farmbot.gantry import DEFAULT_LIMITS
from drivers.tools.config import ToolsConfig
from drivers.tools.parts import pin_guard_parameters
from edge.errors import UserError
from edge.garden.cuts import DEFAULT_CUT_MODELS, CutModel
from edge.perception.servo import OverheadCalibration

ENV_PREFIX = "POLYPRUNE_"
TOPIC_PART = re.compile(r"^[A-Za-z0-9_-]+$")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class GardenConfig(_Model):
    """The garden: which cycle, when it started, what was sown where, which tool cuts."""

    id: str = Field("garden", min_length=1, max_length=64,
                    description="garden id in MQTT topics and the journal")
    cycle: int = Field(1, ge=1, le=10_000, description="cycle number (idempotency keys)")
    cycle_start: dt.date = Field(description="day 0 of the cycle (seeding), local date")
    cycle_days: int = Field(60, ge=1, le=366, description="length of the cycle, days")
    timezone: str = Field("UTC", description="IANA time zone of the garden")
    placement: str = Field("paper-20", description="seed placement: a packaged name or a "
                                                   "JSON file path")
    half: str = Field("left", description="bed half (a key of tools.halves)")
    tool: Literal["rotary", "shears"] = "rotary"
    policy: Literal["none", "analytic", "search"] = "analytic"
    cuts_per_plant: Literal["one", "per-window"] = Field(
        "one", description="a plant the policy names in several sector windows on a prune "
        "day: cut once, or once per window at separate points (AlphaGardenSim's compounding)")
    over_representation: Literal["canopy", "normalised"] = Field(
        "canopy", description="what the analytic policy's 17 % test takes a type's share of: "
        "the canopy's cells (AlphaGardenSim) or the size-normalised coverage v_i (the paper's "
        "diversity)")
    parameters: str = Field("calibrated", description="simulator parameter set name or path")

    @field_validator("id")
    @classmethod
    def _topic_safe(cls, value: str) -> str:
        if not TOPIC_PART.match(value):
            raise ValueError("use letters, digits, '_' and '-' only (it is an MQTT topic level)")
        return value

    @field_validator("timezone")
    @classmethod
    def _zone(cls, value: str) -> str:
        try:
            zoneinfo.ZoneInfo(value)
        except (zoneinfo.ZoneInfoNotFoundError, ValueError):
            raise ValueError(f"unknown time zone {value!r} (use an IANA name such as "
                             "'Europe/Berlin')") from None
        return value

    @property
    def tz(self) -> zoneinfo.ZoneInfo:
        """The garden's time zone."""
        return zoneinfo.ZoneInfo(self.timezone)


class ScheduleConfig(_Model):
    """The daily routine (the seed paper's defaults), local times of the garden."""

    irrigation_time: dt.time = Field(dt.time(9, 0), description="daily irrigation, local time")
    dose_ml: float = Field(200.0, gt=0, le=5000, description="water per plant and day, mL")
    capture_every_min: int = Field(60, ge=1, le=1440, description="overhead capture period")
    estimate_time: dt.time = Field(dt.time(19, 0), description="state estimation, local time")
    prune_time: dt.time = Field(dt.time(19, 30), description="pruning on prune days, local")
    prune_first_day: int = Field(30, ge=0, le=366, description="first prune day of the cycle")
    prune_every_days: int = Field(5, ge=1, le=366, description="days between prune sessions")
    grace_min: int = Field(120, ge=1, le=1440,
                           description="a task later than this after its time is missed")

    @model_validator(mode="after")
    def _order(self) -> ScheduleConfig:
        if self.prune_time <= self.estimate_time:
            raise ValueError("prune_time must be after estimate_time (pruning needs the "
                             "day's state)")
        return self


class TlsConfig(_Model):
    """TLS to the broker: CA file, optional client certificate and key (paths)."""

    ca_file: Path | None = None
    cert_file: Path | None = None
    key_file: Path | None = None

    @model_validator(mode="after")
    def _pair(self) -> TlsConfig:
        if (self.cert_file is None) != (self.key_file is None):
            raise ValueError("cert_file and key_file go together")
        return self


class MqttConfig(_Model):
    """The broker and the topics: `<prefix>/<garden id>/...`."""

    enabled: bool = True
    host: str = Field("localhost", min_length=1)
    port: int = Field(1883, ge=1, le=65535)
    prefix: str = Field("polyprune", min_length=1, max_length=64)
    client_id: str | None = Field(None, max_length=128, description="default: polyprune-<id>")
    username: str | None = None
    password: str | None = Field(None, description="prefer POLYPRUNE_MQTT_PASSWORD")
    tls: TlsConfig | None = None
    keepalive_s: int = Field(30, ge=5, le=3600)
    reconnect_min_s: float = Field(1.0, gt=0, le=60)
    reconnect_max_s: float = Field(5.0, gt=0, le=3600,
                                   description="the longest wait between attempts: the e-stop "
                                               "over MQTT is back this soon after the broker")
    discovery: bool = True
    discovery_prefix: str = Field("homeassistant", min_length=1)

    @field_validator("prefix")
    @classmethod
    def _prefix(cls, value: str) -> str:
        if any(not TOPIC_PART.match(part) for part in value.split("/")):
            raise ValueError("topic levels of letters, digits, '_' and '-', separated by '/'")
        return value

    @model_validator(mode="after")
    def _backoff(self) -> MqttConfig:
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ValueError("reconnect_max_s must be >= reconnect_min_s")
        return self


class FirmwareConfig(_Model):
    """The FarmBot firmware's parameters, uploaded after every reset of the board.

    `preset`: `genesis` (encoders), `express` (the drivers' stall detection) or `defaults`
    (the firmware's own; nothing finds home). `parameters`: overrides by the firmware's
    parameter names (`MOVEMENT_MAX_SPD_X = 800`), each checked against its range. The tools
    add the pin guard of the water valve (drivers.tools).
    """

    preset: str = Field(P.DEFAULT_PRESET, description="genesis | express | defaults")
    parameters: dict[str, int] = Field(default_factory=dict,
                                       description="NAME = value, over the preset")

    @field_validator("preset")
    @classmethod
    def _preset(cls, value: str) -> str:
        if value not in P.PRESETS:
            raise ValueError(f"unknown preset {value!r} (use {', '.join(sorted(P.PRESETS))})")
        return value

    @field_validator("parameters")
    @classmethod
    def _parameters(cls, value: dict[str, int]) -> dict[str, int]:
        for name, number in value.items():
            try:
                pid = P.check_value(name, number)
            except KeyError:
                raise ValueError(f"{name}: not a firmware parameter (use the firmware's "
                                 f"names, e.g. MOVEMENT_MAX_SPD_X)") from None
            if pid in P.MANAGED:
                raise ValueError(f"{name}: the link sets it itself")
        return value

    def values(self) -> dict[int, int]:
        """Parameter id -> value: the preset with the overrides."""
        return {**P.PRESETS[self.preset],
                **{P.param_id(name): number for name, number in self.parameters.items()}}


class HardwareConfig(_Model):
    """Which FarmBot and which GPIO: real ones or the emulated twin."""

    farmbot: str = Field("emulator", description="serial:///dev/... or 'emulator'")
    gpio: Literal["lgpio", "mock"] = "mock"
    time_scale: float = Field(1.0, gt=0, le=10_000,
                              description="firmware clock speed-up (emulator only)")
    x_max_mm: float = Field(DEFAULT_LIMITS.x_max_mm, gt=0, le=10_000,
                            description="gantry travel: the rack left of the bed, two halves")
    y_max_mm: float = Field(DEFAULT_LIMITS.y_max_mm, gt=0, le=10_000)
    z_soil_mm: float = Field(DEFAULT_LIMITS.z_soil_mm, ge=-2000, lt=0)
    z_safe_mm: float = Field(DEFAULT_LIMITS.z_safe_mm, ge=-2000, le=0)
    home_at_start: bool = True
    homing_timeout_s: float = Field(300.0, gt=0, le=3600,
                                    description="the longest one axis may take to home, s")
    link_wait_s: float = Field(180.0, gt=0, le=3600,
                               description="how long an action waits for the link to be "
                                           "ready and homed again (a USB blip, a board "
                                           "reset) before it fails, s")
    firmware: FirmwareConfig = FirmwareConfig()
    canopy_cm: float = Field(30.0, gt=0, le=200,
                             description="emulator: what the depth sensor sees, cm")

    @field_validator("farmbot")
    @classmethod
    def _port(cls, value: str) -> str:
        if value != "emulator" and not value.startswith("serial:///"):
            raise ValueError("use 'emulator' or serial:///dev/... (e.g. serial:///dev/ttyACM0)")
        return value

    @model_validator(mode="after")
    def _z(self) -> HardwareConfig:
        if self.z_soil_mm >= self.z_safe_mm:
            raise ValueError("z_soil_mm must be below z_safe_mm")
        return self


class CameraCalibration(_Model):
    """Marks (or gantry positions) seen in the overhead image: gantry (x, y) mm and the
    image pixel (col, row) of each. At least three, not on one line; an affine map is
    fitted, and each capture is warped into the bed half's frame at `px_per_cm`."""

    gantry_mm: list[tuple[float, float]] = Field(min_length=3)
    overhead_px: list[tuple[float, float]] = Field(min_length=3)
    max_residual_px: float = Field(8.0, gt=0, le=500, description="rms misfit allowed, px")

    @model_validator(mode="after")
    def _fits(self) -> CameraCalibration:
        if len(self.gantry_mm) != len(self.overhead_px):
            raise ValueError(f"{len(self.gantry_mm)} gantry_mm points but "
                             f"{len(self.overhead_px)} overhead_px points: give them in pairs")
        try:
            fitted = OverheadCalibration.fit(self.gantry_mm, self.overhead_px)
        except Exception as exc:
            raise ValueError(str(exc)) from None
        rms = fitted.residual_px(self.gantry_mm, self.overhead_px)
        if rms > self.max_residual_px:
            raise ValueError(f"the pairs do not fit one affine map: misfit {rms:.1f} px (rms)"
                             f" > max_residual_px {self.max_residual_px:g}")
        return self

    def fitted(self) -> OverheadCalibration:
        """The fitted affine map gantry mm -> overhead px."""
        return OverheadCalibration.fit(self.gantry_mm, self.overhead_px)


class CameraConfig(_Model):
    """The overhead camera: http(s)://..., dir:/path, opencv:N or twin. With `calibration`,
    images are warped into the bed half's frame (the twin renders in it already)."""

    source: str = "twin"
    timeout_s: float = Field(10.0, gt=0, le=300)
    max_age_s: float = Field(900.0, gt=0, le=86_400, description="older images are stale")
    username: str | None = None
    password: str | None = Field(None, description="prefer POLYPRUNE_CAMERA_PASSWORD")
    archive_dir: Path = Field(Path("images"), description="captures are kept here")
    px_per_cm: float = Field(4.0, gt=0, le=50, description="image scale on the bed, px/cm")
    twin_px_per_cm: float = Field(4.0, gt=0, le=50, description="twin render scale, px/cm")
    calibration: CameraCalibration | None = None

    @field_validator("source")
    @classmethod
    def _source(cls, value: str) -> str:
        ok = (value.startswith(("http://", "https://")) or value == "twin"
              or (value.startswith("dir:") and len(value) > 4)
              or (value.startswith("opencv:") and len(value) > 7))
        if not ok:
            raise ValueError("use http://..., dir:/path, opencv:N or twin")
        return value


class PerceptionConfig(_Model):
    """How a capture becomes a GardenState: segmentation, then bounding-disk tracking.

    `segmentation = "onnx"` runs the exported model (`model`); `"twin-truth"` takes the
    twin camera's exact label map (only with camera.source = "twin"). Prune points come from
    the heatmap model (`prune_points = "model"`, `prune_point_model`) or the baseline.
    Relative model paths are relative to the configuration file's folder.
    """

    segmentation: Literal["onnx", "twin-truth"] = "twin-truth"
    model: Path = Path("models/segmentation.onnx")
    flip_tta: bool = Field(True, description="also segment the mirror image and average "
                                             "(better labels, twice the time)")
    tracker: Literal["bfs", "kmeans", "mixed"] = Field(
        "kmeans", description="K-Means: the best of the three on gardens grown with the "
        "calibrated set (edge/tracking/mixed.py says why)")
    prune_points: Literal["model", "baseline"] = "baseline"
    prune_point_model: Path = Path("models/prunepoints.onnx")
    history_days: int = Field(5, ge=2, le=30, description="states used for the shrink trend")
    servo: bool = Field(False, description="visual servoing with the on-board camera before "
                                           "each cut")
    onboard_camera: str = Field("twin", description="opencv:N or twin")
    onboard_fov_deg: float = Field(62.2, ge=1, le=170, description="horizontal field of view")
    onboard_width_px: int = Field(640, ge=8, le=10_000)
    onboard_height_px: int = Field(480, ge=8, le=10_000)
    onboard_camera_height_cm: float = Field(70.0, gt=0, le=500,
                                            description="camera above the soil at z_safe")
    servo_failure: Literal["skip", "operator", "planned"] = Field(
        "skip", description="when servoing fails: skip the cut, wait for an operator's "
                            "cmd/correct, or cut at the planned point")
    operator_timeout_s: float = Field(900.0, gt=0, le=86_400,
                                      description="wait for a correction this long, then skip")
    verify_cuts: bool = Field(True, description="compare on-board images of the leaf before "
                                                "and after each cut (needs the on-board camera)")

    @field_validator("onboard_camera")
    @classmethod
    def _onboard(cls, value: str) -> str:
        if value != "twin" and not (value.startswith("opencv:") and len(value) > 7):
            raise ValueError("use opencv:N or twin")
        return value


class TwinConfig(_Model):
    """The digital twin's world (camera.source = "twin" with the firmware emulator): how a
    cut takes leaves. A leaf whose blade passes within the reach of the tool's tip is taken
    with the probability (else pushed aside). The rotary pruner's blades reach further and
    take more (seed paper VIII: it completes more cuts and damages neighbours); the shears
    cut cleaner and miss more often. A plant that lost a leaf to a torn (rotary) cut does
    not grow for the recovery days after (edge.garden.cuts)."""

    rotary_reach_cm: float = Field(DEFAULT_CUT_MODELS["rotary"].reach_cm, gt=0, le=50)
    rotary_take_probability: float = Field(DEFAULT_CUT_MODELS["rotary"].take_probability,
                                           ge=0, le=1)
    shears_reach_cm: float = Field(DEFAULT_CUT_MODELS["shears"].reach_cm, gt=0, le=50)
    shears_take_probability: float = Field(DEFAULT_CUT_MODELS["shears"].take_probability,
                                           ge=0, le=1)
    rotary_recovery_days: int = Field(DEFAULT_CUT_MODELS["rotary"].recovery_days, ge=0, le=60)
    shears_recovery_days: int = Field(DEFAULT_CUT_MODELS["shears"].recovery_days, ge=0, le=60)

    def cut_models(self) -> dict[str, CutModel]:
        """The world's cut model of each tool."""
        return {"rotary": CutModel(self.rotary_reach_cm, self.rotary_take_probability,
                                   self.rotary_recovery_days),
                "shears": CutModel(self.shears_reach_cm, self.shears_take_probability,
                                   self.shears_recovery_days)}


class ServiceConfig(_Model):
    """Where the service keeps its data, and how it watches its worker."""

    data_dir: Path = Field(Path("/var/lib/polyprune"), description="journal, images")
    journal: Path = Field(Path("journal.sqlite"), description="relative to data_dir")
    worker_stuck_s: float = Field(900.0, gt=0, le=86_400,
                                  description="a worker job longer than this is stuck")
    loop_tick_s: float = Field(1.0, gt=0, le=60, description="health check period, s")
    return_tool_s: float = Field(45.0, gt=0, le=600,
                                 description="on stop, how long putting the tool on the "
                                             "mount back in its rack may take, s")


class AppConfig(_Model):
    """The whole file."""

    garden: GardenConfig
    schedule: ScheduleConfig = ScheduleConfig()
    mqtt: MqttConfig = MqttConfig()
    hardware: HardwareConfig = HardwareConfig()
    tools: ToolsConfig = ToolsConfig()
    camera: CameraConfig = CameraConfig()
    perception: PerceptionConfig = PerceptionConfig()
    twin: TwinConfig = TwinConfig()
    service: ServiceConfig = ServiceConfig()

    @model_validator(mode="after")
    def _cross(self) -> AppConfig:
        if self.garden.half not in self.tools.halves:
            raise ValueError(f"garden.half {self.garden.half!r} is not one of tools.halves "
                             f"({sorted(self.tools.halves)})")
        half = self.tools.halves[self.garden.half]
        hw = self.hardware
        for axis, origin, size_cm, top in (("x", half.origin_x_mm, half.size_x_cm, hw.x_max_mm),
                                           ("y", half.origin_y_mm, half.size_y_cm, hw.y_max_mm)):
            end = origin + 10.0 * size_cm
            if origin < 0 or end > top:
                raise ValueError(
                    f"tools.halves.{self.garden.half} spans {axis} {origin:g}..{end:g} mm, "
                    f"outside the gantry's 0..{top:g} mm (hardware.{axis}_max_mm): part of "
                    "the bed half could not be reached")
        if self.perception.servo and self.perception.onboard_camera == "twin" and \
                self.camera.source != "twin":
            raise ValueError("perception.onboard_camera 'twin' needs camera.source 'twin'")
        if self.perception.segmentation == "twin-truth" and self.camera.source != "twin":
            raise ValueError("perception.segmentation 'twin-truth' needs camera.source 'twin'")
        if self.schedule.prune_first_day >= self.garden.cycle_days:
            raise ValueError("schedule.prune_first_day must lie inside the cycle "
                             "(below garden.cycle_days)")
        rotary, nozzle = self.tools.rotary, self.tools.nozzle
        for what, key, guard in (
            ("the water valve", "tools.nozzle",
             pin_guard_parameters(nozzle.valve, nozzle.pin_guard, nozzle.valve_max_open_s)),
            ("the rotary motor", "tools.rotary",
             pin_guard_parameters(rotary.motor, rotary.motor_pin_guard, rotary.motor_max_on_s)),
        ):
            for pid, value in guard.items():
                name = P.BY_ID[pid].name
                if self.hardware.firmware.parameters.get(name, value) != value:
                    raise ValueError(f"hardware.firmware.parameters.{name}: {what}'s pin "
                                     f"guard needs {value} ({key})")
        return self

    def data_path(self, path: Path) -> Path:
        """`path` under service.data_dir unless absolute."""
        return path if path.is_absolute() else self.service.data_dir / path

    @property
    def journal_path(self) -> Path:
        """The journal's file."""
        return self.data_path(self.service.journal)


def format_errors(exc: ValidationError, where: str) -> str:
    """One line per problem: `where: key.path: message`."""
    lines = []
    for err in exc.errors():
        path = ".".join(str(p) for p in err["loc"]) or "(top level)"
        message = err["msg"].removeprefix("Value error, ")
        lines.append(f"{where}: {path}: {message}")
    return "\n".join(lines)


def _secret(env: Mapping[str, str], name: str, credential: str) -> str | None:
    if env.get(ENV_PREFIX + name):
        return env[ENV_PREFIX + name]
    folder = env.get("CREDENTIALS_DIRECTORY")
    if folder:
        path = Path(folder) / credential
        if path.is_file():
            return path.read_text().strip() or None  # an empty credential file: not set
    return None


def apply_environment(doc: dict[str, Any], env: Mapping[str, str]) -> dict[str, Any]:
    """The document with secrets from the environment / systemd credentials put in."""
    doc = {key: dict(value) if isinstance(value, dict) else value for key, value in doc.items()}
    mqtt = doc.setdefault("mqtt", {})
    camera = doc.setdefault("camera", {})
    if not isinstance(mqtt, dict) or not isinstance(camera, dict):
        return doc
    for section, key, name, credential in (
        (mqtt, "username", "MQTT_USERNAME", "mqtt_username"),
        (mqtt, "password", "MQTT_PASSWORD", "mqtt_password"),
        (camera, "password", "CAMERA_PASSWORD", "camera_password"),
    ):
        value = _secret(env, name, credential)
        if value is not None:
            section[key] = value
    if env.get(ENV_PREFIX + "MQTT_HOST"):
        mqtt["host"] = env[ENV_PREFIX + "MQTT_HOST"]
    if env.get(ENV_PREFIX + "MQTT_PORT"):
        mqtt["port"] = env[ENV_PREFIX + "MQTT_PORT"]
    return doc


def parse_config(doc: Mapping[str, Any], where: str = "config",
                 env: Mapping[str, str] | None = None) -> AppConfig:
    """An AppConfig from a TOML document; UserError listing every problem with its key path."""
    data = apply_environment(dict(doc), os.environ if env is None else env)
    try:
        return AppConfig.model_validate(data)
    except ValidationError as exc:
        raise UserError(format_errors(exc, where)) from None


def read_config_text(path: str | Path) -> str:
    """The text of the configuration file at `path` (UserError naming the file)."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise UserError(f"cannot read config file {path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise UserError(f"{path}: not a TOML text file (byte 0x{exc.object[exc.start]:02x} "
                        f"at offset {exc.start} is not UTF-8)") from None


def config_from_text(text: str, where: str, env: Mapping[str, str] | None = None
                     ) -> AppConfig:
    """Validate a configuration's TOML `text` (UserError naming `where` and the key path)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{where}: not valid TOML ({exc})") from None
    return parse_config(doc, where, env)


def load_config(path: str | Path, env: Mapping[str, str] | None = None) -> AppConfig:
    """Read and validate the TOML file at `path` (UserError naming file and key path)."""
    return config_from_text(read_config_text(path), str(path), env)
