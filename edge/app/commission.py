"""`polyprune commission`: guided steps that measure what a first start on a real FarmBot
needs and write it into the configuration file.

    origin   each bed half's origin: jog the gantry over the half's (0, 0) corner, confirm
    slots    each rack slot: jog the empty tool mount down onto the tool in its slot, confirm
    camera   three or more marks: jog over each, read its pixel in the overhead capture
    depth    the depth sensor's curve: at several heights over a flat board, enter what a
             ruler says the distance is
    flow     the nozzle's flow: one dose into a measuring cup, enter the mL

Each step writes its values (and `measured = true`, `calibration_measured`,
`flow_measured`) into the file as soon as it is done, after checking that the whole file
still validates; a backup of the file as it was is kept beside it first. A skipped or
failed step writes nothing. Jogging uses the gantry's soft limits like every other move,
and the tools are made safe when the command ends, fails or is interrupted.
"""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2

from drivers.camera.sources import CameraError, CameraSource
from drivers.farmbot.cli import check_port
from drivers.farmbot.errors import FarmbotError
from drivers.farmbot.gantry import Gantry
from drivers.tools.config import ToolsConfig
from drivers.tools.depth import DepthCalibration
from drivers.tools.errors import ToolConfigError, ToolError
from edge.app.commissioning import COMMISSION_STEPS, missing_by_step
from edge.app.config import AppConfig, CameraCalibration, config_from_text, read_config_text
from edge.app.config_edit import ConfigEditError, TablePath, TomlValue, has_path, set_values
from edge.app.hardware import Hardware
from edge.errors import UserError

STEPS = COMMISSION_STEPS
# horizontal jogs below the safe height longer than this are refused (raise first, or goto)
LOW_JOG_MAX_MM = 50.0
Position3 = tuple[float, float, float]
MIN_DEPTH_PAIRS = 2
MIN_CAMERA_MARKS = 3

JOG_HELP = """\
  x|y|z MM     move by MM along one axis (x 10, z -5)
  goto X Y [Z] travel there the safe way (up, across, down), gantry mm
  up           raise to the safe height
  where        the position now
  ok           record this position
  skip         leave this measurement as it is
  quit         stop commissioning (what is written stays written)"""


class CommissionAborted(Exception):
    """The operator quit, or the input ended."""


class Prompt(Protocol):
    """Where the guide asks and tells: a terminal, or a script in the tests."""

    async def ask(self, question: str) -> str:
        """The operator's answer to `question` (CommissionAborted when input ends)."""

    def say(self, text: str) -> None:
        """Show `text`."""


class ConsolePrompt:
    """stdin / stdout."""

    async def ask(self, question: str) -> str:
        try:
            return await asyncio.to_thread(input, question)
        except EOFError:
            raise CommissionAborted("input ended") from None

    def say(self, text: str) -> None:
        print(text, flush=True)


@dataclass
class ConfigFile:
    """The configuration file being commissioned: its text, validated before each write."""

    path: Path
    env: dict[str, str] | None = None
    backup: Path | None = None
    text: str = field(init=False)
    config: AppConfig = field(init=False)

    def __post_init__(self) -> None:
        self.text = read_config_text(self.path)
        self.config = config_from_text(self.text, str(self.path), self.env)

    def has(self, path: TablePath) -> bool:
        """Whether the file itself sets `path` (not only the defaults)."""
        return has_path(self.text, path)

    def write(self, tables: Sequence[tuple[TablePath, dict[str, TomlValue]]]) -> AppConfig:
        """Set every table's values, validate the whole file, then replace it (a backup
        first); UserError (nothing written) when the result would not validate."""
        text = self.text
        try:
            for path, values in tables:
                text = set_values(text, path, values)
        except ConfigEditError as exc:
            raise UserError(f"{self.path}: {exc}") from None
        config = config_from_text(text, str(self.path), self.env)
        if self.backup is None:
            stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
            self.backup = self.path.with_name(f"{self.path.name}.{stamp}.bak")
            shutil.copy2(self.path, self.backup)
        temporary = self.path.with_name(f".{self.path.name}.commission")
        temporary.write_text(text, encoding="utf-8")
        with contextlib.suppress(OSError):
            os.chmod(temporary, self.path.stat().st_mode)
        os.replace(temporary, self.path)
        self.text, self.config = text, config
        return config


def _numbers(words: Sequence[str], count: Sequence[int], what: str) -> list[float]:
    if len(words) not in count:
        raise ValueError(f"{what}: give {' or '.join(map(str, count))} numbers")
    try:
        return [float(w) for w in words]
    except ValueError:
        raise ValueError(f"{what}: not a number in {' '.join(words)!r}") from None


def _dump(model: Any) -> dict[str, TomlValue]:
    return {key: value for key, value in model.model_dump().items()
            if isinstance(value, bool | int | float | str)}


class Commissioner:
    """The guided steps over a started Hardware of the file's configuration."""

    def __init__(self, file: ConfigFile, hardware: Hardware, prompt: Prompt, *,
                 camera: CameraSource | None = None,
                 captures_dir: Path | None = None) -> None:
        self.file = file
        self.hardware = hardware
        self.prompt = prompt
        self.camera = camera
        self.captures_dir = captures_dir
        self.written: list[str] = []
        self._helped = False

    @property
    def gantry(self) -> Gantry:
        assert self.hardware.gantry is not None, "the hardware is not started"
        return self.hardware.gantry

    @property
    def tools_config(self) -> ToolsConfig:
        return self.file.config.tools

    async def run(self, steps: Sequence[str]) -> list[str]:
        """Each step in turn; the names of those written."""
        actions: dict[str, Callable[[], Any]] = {
            "origin": self.origin, "slots": self.slots, "camera": self.camera_marks,
            "depth": self.depth, "flow": self.flow,
        }
        for name in steps:
            self.prompt.say(f"\n== {name} ==")
            await actions[name]()
        return self.written

    def _record(self, what: str, tables: Sequence[tuple[TablePath, dict[str, TomlValue]]]
                ) -> None:
        try:
            self.file.write(tables)
        except UserError as exc:
            self.prompt.say(f"  not written: {exc}")
            return
        self.written.append(what)
        self.prompt.say(f"  written: {what} -> {self.file.path}")

    # -- jogging -----------------------------------------------------------------------

    async def jog(self, what: str, *, extra: Sequence[str] = ()) -> Position3 | str | None:
        """Jog until the operator confirms: the position (mm), None for `skip`, or one of
        the `extra` words when given."""
        if not self._helped:
            self.prompt.say(JOG_HELP)
            self._helped = True
        if extra:
            self.prompt.say(f"  ({' or '.join(extra)} to finish; help lists the commands)")
        while True:
            answer = (await self.prompt.ask(f"{what} > ")).strip().lower()
            words = answer.split()
            if not words or words[0] in ("help", "?"):
                self.prompt.say(JOG_HELP)
                continue
            command, args = words[0], words[1:]
            try:
                if command == "ok":
                    position = await self.gantry.position()
                    return position.x_mm, position.y_mm, position.z_mm
                if command == "skip":
                    return None
                if command == "quit":
                    raise CommissionAborted("quit")
                if command in extra:
                    return command
                if command == "where":
                    await self._say_where()
                elif command in ("x", "y", "z"):
                    (delta,) = _numbers(args, (1,), command)
                    await self._jog_axis(command, delta)
                elif command == "goto":
                    target = _numbers(args, (2, 3), "goto")
                    here = await self.gantry.position()
                    z_mm = target[2] if len(target) == 3 else here.z_mm
                    await self.gantry.travel_to(target[0], target[1], z_mm)
                    await self._say_where()
                elif command == "up":
                    here = await self.gantry.position()
                    await self.gantry.move_to(here.x_mm, here.y_mm, self.gantry.limits.z_safe_mm)
                    await self._say_where()
                else:
                    self.prompt.say(f"  unknown command {command!r} (help lists them)")
            except ValueError as exc:  # bad numbers and LimitError: nothing was sent
                self.prompt.say(f"  refused: {exc}")
            except FarmbotError as exc:
                self.prompt.say(f"  the gantry failed: {exc}")

    async def _jog_axis(self, axis: str, delta_mm: float) -> None:
        here = await self.gantry.position()
        if axis in "xy" and here.z_mm < self.gantry.limits.z_safe_mm \
                and abs(delta_mm) > LOW_JOG_MAX_MM:
            raise ValueError(f"{axis} {delta_mm:g}: more than {LOW_JOG_MAX_MM:g} mm sideways "
                             "below the safe height; raise first (up) or use goto")
        moves = {"x": (delta_mm, 0.0, 0.0), "y": (0.0, delta_mm, 0.0), "z": (0.0, 0.0, delta_mm)}
        await self.gantry.move_by(*moves[axis])
        await self._say_where()

    async def _say_where(self) -> None:
        position = await self.gantry.position()
        self.prompt.say(f"  at x {position.x_mm:.1f}, y {position.y_mm:.1f}, "
                        f"z {position.z_mm:.1f} mm")

    async def _number(self, question: str, low: float, high: float) -> float | None:
        """A number in [low, high] from the operator; None for an empty answer."""
        while True:
            answer = (await self.prompt.ask(question)).strip()
            if not answer:
                return None
            if answer.lower() == "quit":
                raise CommissionAborted("quit")
            try:
                value = float(answer)
            except ValueError:
                self.prompt.say(f"  not a number: {answer!r}")
                continue
            if low <= value <= high:
                return value
            self.prompt.say(f"  {value:g} is outside {low:g}..{high:g}")

    # -- steps -------------------------------------------------------------------------

    async def origin(self) -> None:
        """Every bed half's origin, gantry mm, from the tool mount over its (0, 0) corner."""
        for name in sorted(self.tools_config.halves):
            self.prompt.say(f"Bed half {name!r}: jog the tool mount's centre over the half's "
                            "(0, 0) corner, where its x and y edges meet.")
            found = await self.jog(f"origin {name}")
            if not isinstance(found, tuple):
                self.prompt.say(f"  origin {name}: skipped")
                continue
            update: dict[str, TomlValue] = {
                "origin_x_mm": round(found[0], 1), "origin_y_mm": round(found[1], 1),
                "measured": True}
            if self.file.has(("tools", "halves", name)):
                tables = [(("tools", "halves", name), update)]
            else:  # halves from the defaults: write them all, or this one replaces them
                halves = dict(self.tools_config.halves)
                halves[name] = halves[name].model_copy(update=update)
                tables = [(("tools", "halves", n), _dump(half))
                          for n, half in sorted(halves.items())]
            self._record(f"tools.halves.{name}", tables)

    async def slots(self) -> None:
        """Every rack slot's docking position, gantry mm."""
        for name in sorted(self.tools_config.slots()):
            self.prompt.say(f"Slot {name!r}: with nothing on the tool mount, jog over the "
                            "tool in its slot and lower until the mount's magnet holds the "
                            "tool (its docking height).")
            found = await self.jog(f"slot {name}")
            if not isinstance(found, tuple):
                self.prompt.say(f"  slot {name}: skipped")
                continue
            update: dict[str, TomlValue] = {
                "x_mm": round(found[0], 1), "y_mm": round(found[1], 1),
                "z_mm": round(found[2], 1), "measured": True}
            self._record(f"slot {name}", self._slot_tables(name, update))
            self.prompt.say("  raise straight up (z): the rack keeps the tool in its slot")

    def _slot_tables(self, name: str, update: dict[str, TomlValue]
                     ) -> list[tuple[TablePath, dict[str, TomlValue]]]:
        tools = self.tools_config
        if name == "nozzle":
            assert tools.nozzle.slot is not None
            path: TablePath = ("tools", "nozzle", "slot")
            if self.file.has(path):
                return [(path, update)]
            return [(path, _dump(tools.nozzle.slot.model_copy(update=update)))]
        base: TablePath = ("tools", "rotary", "variants")
        if self.file.has((*base, name, "slot")):
            return [((*base, name, "slot"), update)]
        variants = dict(tools.rotary.variants)
        variants[name] = variants[name].model_copy(
            update={"slot": variants[name].slot.model_copy(update=update)})
        if self.file.has((*base, name)):
            return [((*base, name, "slot"), _dump(variants[name].slot))]
        # variants from the defaults: write them all, or the file's one would replace them
        tables: list[tuple[TablePath, dict[str, TomlValue]]] = []
        for n, variant in sorted(variants.items()):
            tables += [((*base, n), {"cut_axis": variant.cut_axis}),
                       ((*base, n, "slot"), _dump(variant.slot)),
                       ((*base, n, "geometry"), _dump(variant.geometry))]
        return tables

    async def camera_marks(self) -> None:
        """Three or more (gantry mm, overhead px) pairs for the overhead camera's map."""
        self.prompt.say(
            "Camera marks: jog the tool mount over a mark the overhead camera sees (or use "
            "the mount itself as the mark), confirm, then give the mark's pixel (column "
            f"row) in the overhead image. At least {MIN_CAMERA_MARKS}, spread over the bed "
            "and not on one line; `done` ends.")
        gantry_mm: list[tuple[float, float]] = []
        overhead_px: list[tuple[float, float]] = []
        while True:
            mark = len(gantry_mm) + 1
            extra = ("done",) if mark > MIN_CAMERA_MARKS else ()
            found = await self.jog(f"mark {mark}", extra=extra)
            if found == "done":
                break
            if not isinstance(found, tuple):
                self.prompt.say("  camera marks: skipped")
                return
            await self._save_capture(mark)
            pixel = await self._pixel(mark)
            if pixel is None:
                continue
            gantry_mm.append((round(found[0], 1), round(found[1], 1)))
            overhead_px.append(pixel)
        try:
            fitted = CameraCalibration(gantry_mm=gantry_mm, overhead_px=overhead_px)
        except ValueError as exc:
            self.prompt.say(f"  not written: the marks do not fit one map: {exc}")
            return
        rms = fitted.fitted().residual_px(gantry_mm, overhead_px)
        self.prompt.say(f"  {len(gantry_mm)} marks fit one map within {rms:.1f} px (rms)")
        self._record("camera.calibration", [(("camera", "calibration"), {
            "gantry_mm": [list(p) for p in gantry_mm],
            "overhead_px": [list(p) for p in overhead_px]})])

    async def _save_capture(self, mark: int) -> None:
        if self.camera is None or self.captures_dir is None:
            return
        try:
            capture = await self.camera.capture()
        except CameraError as exc:
            self.prompt.say(f"  no capture: {exc}")
            return
        self.captures_dir.mkdir(parents=True, exist_ok=True)
        path = self.captures_dir / f"mark-{mark}.png"
        if cv2.imwrite(str(path), capture.image_bgr):
            self.prompt.say(f"  capture with the gantry here: {path}")

    async def _pixel(self, mark: int) -> tuple[float, float] | None:
        while True:
            answer = (await self.prompt.ask(f"mark {mark} pixel (column row; Enter: "
                                            "jog again) > ")).strip()
            if not answer:
                return None
            if answer.lower() == "quit":
                raise CommissionAborted("quit")
            try:
                col, row = _numbers(answer.split(), (2,), "pixel")
            except ValueError as exc:
                self.prompt.say(f"  {exc}")
                continue
            if col < 0 or row < 0:
                self.prompt.say("  pixels count from 0 at the image's top-left corner")
                continue
            return col, row

    async def depth(self) -> None:
        """(raw reading, ruler cm) pairs over a flat board, fitted and written."""
        depth = self.hardware.tools.depth if self.hardware.tools is not None else None
        if depth is None:
            raise RuntimeError("the hardware is not started")
        config = self.tools_config.depth
        self.prompt.say(
            "Depth sensor: lay a flat board under the sensor. At each height, confirm, then "
            "enter the distance a ruler gives from the sensor's face to the board, cm. "
            f"Spread the heights over {config.min_cm:g}-{config.max_cm:g} cm; five pairs "
            f"make a good curve, {MIN_DEPTH_PAIRS} is the least; `done` ends.")
        pairs: list[tuple[int, float]] = []
        while True:
            extra = ("done",) if len(pairs) >= MIN_DEPTH_PAIRS else ()
            found = await self.jog(f"depth pair {len(pairs) + 1}", extra=extra)
            if found == "done":
                break
            if not isinstance(found, tuple):
                self.prompt.say("  depth curve: skipped")
                return
            try:
                raw, samples = await depth.read_raw()
            except (FarmbotError, ToolError) as exc:
                self.prompt.say(f"  the sensor could not be read: {exc}")
                continue
            self.prompt.say(f"  raw reading {raw:g} (samples {', '.join(map(str, samples))})")
            cm = await self._number("distance by the ruler, cm (Enter: jog again) > ",
                                    0.1, 500.0)
            if cm is not None:
                pairs.append((round(raw), cm))
        try:
            fitted = DepthCalibration.fit(pairs, config.max_fit_error_cm)
        except ToolConfigError as exc:
            self.prompt.say(f"  not written: {exc}")
            return
        self.prompt.say(f"  {len(pairs)} pairs fit the sensor's curve within "
                        f"{fitted.max_error_cm:.2f} cm")
        self._record("tools.depth.calibration", [(("tools", "depth"), {
            "calibration": [list(p) for p in sorted(pairs)], "calibration_measured": True})])

    async def flow(self) -> None:
        """The nozzle's flow from doses into a measuring cup, mL/s."""
        tools = self.hardware.tools
        if tools is None:
            raise RuntimeError("the hardware is not started")
        nozzle = self.tools_config.nozzle
        open_s = nozzle.dose_ml / nozzle.flow_ml_per_s
        self.prompt.say(
            f"Nozzle flow: hold a measuring cup under the water outlet. Each dose opens the "
            f"valve for {open_s:.2f} s (dose_ml {nozzle.dose_ml:g} at the configured "
            f"{nozzle.flow_ml_per_s:.1f} mL/s); then enter the mL in the cup.")
        given_ml = 0.0
        open_total_s = 0.0
        while True:
            answer = (await self.prompt.ask(
                "Enter: give a dose; skip: leave the flow; done: write it > ")).strip().lower()
            if answer == "quit":
                raise CommissionAborted("quit")
            if answer == "skip":
                self.prompt.say("  nozzle flow: skipped")
                return
            if answer == "done":
                if open_total_s == 0:
                    self.prompt.say("  give a dose first")
                    continue
                break
            if answer:
                self.prompt.say(f"  unknown answer {answer!r}")
                continue
            try:
                dose = await tools.nozzle.dose(nozzle.dose_ml)
            except (FarmbotError, ToolError) as exc:
                self.prompt.say(f"  the dose failed: {exc}")
                continue
            ml = await self._number("mL in the cup (Enter: do not count this dose) > ",
                                    0.0, 10_000.0)
            if ml is None:
                continue
            given_ml += ml
            open_total_s += dose.open_s
            self.prompt.say(f"  {given_ml / open_total_s:.1f} mL/s so far")
        flow = round(given_ml / open_total_s, 3)
        if flow <= 0:
            self.prompt.say("  not written: no water came out")
            return
        self._record("tools.nozzle.flow_ml_per_s", [(("tools", "nozzle"), {
            "flow_ml_per_s": flow, "flow_measured": True})])


def default_steps(config: AppConfig) -> list[str]:
    """The steps still needed by `config` (every step on the emulator)."""
    if config.hardware.farmbot == "emulator":
        return list(STEPS)
    return list(missing_by_step(config))


async def commission(file: ConfigFile, steps: Sequence[str], prompt: Prompt, *,
                     captures_dir: Path | None = None,
                     hardware: Hardware | None = None,
                     camera: CameraSource | None = None) -> list[str]:
    """Start the hardware of `file`'s configuration, run `steps`, make everything safe and
    close; the steps written."""
    if hardware is None:
        try:
            check_port(file.config.hardware.farmbot)
        except UserError as exc:
            raise UserError(f"hardware.farmbot: {str(exc).removeprefix('--port ')}") from None
        hardware = Hardware(file.config)
    commissioner = Commissioner(file, hardware, prompt, camera=camera,
                                captures_dir=captures_dir)
    try:
        prompt.say("connecting to the FarmBot and homing ...")
        try:
            await hardware.start()
        except (FarmbotError, ToolError, OSError) as exc:
            raise UserError(f"the machine could not be started: {type(exc).__name__}: "
                            f"{exc} (is the service stopped? `sudo systemctl stop "
                            "polyprune`)") from None
        await commissioner.run(steps)
    except CommissionAborted as exc:
        prompt.say(f"commissioning stopped ({exc})")
    finally:
        await hardware.close()
        if camera is not None:
            camera.close()
    return commissioner.written
