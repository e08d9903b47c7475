"""The pruning tools, the water nozzle, the depth sensor and the tool rack.

Built on the gantry API (`drivers.farmbot.gantry`) and gpiozero. Each output is a Pi GPIO
pin or a FarmBot board pin, chosen in configuration (`config`), behind the small
interfaces of `outputs`:

- `config`: pydantic models (`ToolsConfig` and its parts), units in the field names;
- `geometry`: bed cm to gantry mm, cut angles, rotary variant choice, cut height;
- `outputs`: Switch, AngleServo, SpeedServo, AnalogInput on GPIO or firmware pins;
- `depth`: the Sharp sensor's calibration curve and valid range;
- `parts`: rotary motor, shears, water nozzle (with its open-time limit);
- `motion`, `rack`: tool-safe moves; mounting and unmounting, verified on the UTM pin;
- `toolkit`: `ToolKit.prune()` / `ToolKit.irrigate()` and the safety around them;
- `records`: the structured records those return;
- `emulation`: the rack and the depth sensor for the firmware emulator;
- `cli`: `polyprune hw rotary|shears|nozzle|depth`.
"""

from drivers.tools.config import (
    BedHalf,
    DepthConfig,
    FirmwareAnalogInput,
    FirmwareOutput,
    FirmwareServo,
    GpioOutput,
    GpioServo,
    Mcp3008Input,
    NozzleConfig,
    RotaryConfig,
    RotaryVariant,
    ShearsConfig,
    ToolGeometry,
    ToolsConfig,
    ToolSlot,
)
from drivers.tools.depth import DepthCalibration, DepthReading, DepthSensor
from drivers.tools.errors import (
    DepthOutOfRange,
    DeviceClosed,
    SequenceFailed,
    ToolConfigError,
    ToolError,
    ToolMountError,
    TravelRefused,
)
from drivers.tools.geometry import BedTransform, rotary_cut_axis, shears_cut_angle_deg
from drivers.tools.records import IrrigationRecord, PartRecord, PruneRecord, StepRecord
from drivers.tools.toolkit import ToolKit, firmware_parameters, safe_outputs, short_path

__all__ = [
    "BedHalf",
    "BedTransform",
    "DepthCalibration",
    "DepthConfig",
    "DepthOutOfRange",
    "DepthReading",
    "DepthSensor",
    "DeviceClosed",
    "FirmwareAnalogInput",
    "FirmwareOutput",
    "FirmwareServo",
    "GpioOutput",
    "GpioServo",
    "IrrigationRecord",
    "Mcp3008Input",
    "NozzleConfig",
    "PartRecord",
    "PruneRecord",
    "RotaryConfig",
    "RotaryVariant",
    "SequenceFailed",
    "ShearsConfig",
    "StepRecord",
    "ToolConfigError",
    "ToolError",
    "ToolGeometry",
    "ToolKit",
    "ToolMountError",
    "ToolSlot",
    "ToolsConfig",
    "TravelRefused",
    "firmware_parameters",
    "rotary_cut_axis",
    "safe_outputs",
    "shears_cut_angle_deg",
    "short_path",
]
