"""Model cards: the JSON beside each exported ONNX model, and loading both with checks."""

from __future__ import annotations

from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from edge.errors import UserError

MODELS_DIR = Path(__file__).resolve().parents[2] / "models"


class ModelError(UserError):
    """A model file or its card is missing, corrupt or does not match what is expected."""


class OnnxIO(BaseModel):
    model_config = ConfigDict(extra="allow")
    file: str
    input: str
    output: str
    output_layout: str = ""
    side_multiple_px: int = Field(default=1, ge=1)  # input height and width divide by it


class Normalisation(BaseModel):
    model_config = ConfigDict(extra="forbid")
    mean: tuple[float, float, float]
    std: tuple[float, float, float]


class SegmentationCard(BaseModel):
    """What a segmentation model expects and produces (see models/*.json)."""

    model_config = ConfigDict(extra="allow")
    name: str
    onnx: OnnxIO
    classes: list[str]
    colours_rgb: list[tuple[int, int, int]]
    normalisation: Normalisation
    px_per_cm: float = Field(gt=0)
    tile_px: int = Field(ge=32)
    tile_overlap_px: int = Field(ge=0)
    metrics: dict[str, object] = Field(default_factory=dict)


CardT = TypeVar("CardT", bound=BaseModel)


def load_card(path: Path, card_type: type[CardT]) -> CardT:
    try:
        text = path.read_text()
    except OSError as exc:
        raise ModelError(f"model card {path} cannot be read: {exc.strerror}") from None
    try:
        return card_type.model_validate_json(text)
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(p) for p in first["loc"]) or "(file)"
        raise ModelError(f"model card {path}: {loc}: {first['msg']}") from None


def open_session(path: Path, threads: int | None = None):  # -> onnxruntime.InferenceSession
    """An onnxruntime CPU session for `path`, with a clear error for a missing or bad file."""
    import onnxruntime as ort

    if not path.is_file():
        raise ModelError(f"model file {path} does not exist")
    opts = ort.SessionOptions()
    if threads:
        opts.intra_op_num_threads = threads
    opts.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types for bad files
        raise ModelError(f"model file {path} is not a loadable ONNX model: {exc}") from None


def check_io(session, path: Path, input_name: str, output_name: str, channels: int) -> None:
    """Refuse a model whose single input / output are not named and shaped as the card says."""
    inputs, outputs = session.get_inputs(), session.get_outputs()
    if [i.name for i in inputs] != [input_name]:
        raise ModelError(f"model {path} has inputs {[i.name for i in inputs]},"
                         f" its card expects [{input_name!r}]")
    if output_name not in [o.name for o in outputs]:
        raise ModelError(f"model {path} has outputs {[o.name for o in outputs]},"
                         f" its card expects {output_name!r}")
    shape = inputs[0].shape
    if len(shape) != 4 or shape[1] != channels:
        raise ModelError(f"model {path} input shape {shape} is not (N, {channels}, H, W)")
    if inputs[0].type != "tensor(float)":
        raise ModelError(f"model {path} input type {inputs[0].type} is not float32")
