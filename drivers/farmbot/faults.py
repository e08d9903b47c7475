"""Faults on demand for the firmware emulator: what a flaky board, cable or UART does.

`FirmwareEmulator.faults` is a `Faults`; each rule applies once (or `count` times) to the
emulator it belongs to, then is gone. Line noise is modelled by `garble()`: the damage a
noisy USB-serial line does to a line of output (high bits set, a stray byte).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from drivers.farmbot import params as P
from drivers.farmbot.codec import R_DONE

if TYPE_CHECKING:
    from drivers.farmbot.emulator import FirmwareEmulator


class Faults:
    """Faults on demand, for tests. Each applies to the emulator it belongs to."""

    def __init__(self, emulator: FirmwareEmulator) -> None:
        self._emulator = emulator
        self.drop: list[tuple[int, int]] = []  # (report code, remaining count)
        self.garble: list[tuple[int | None, int]] = []
        self.reset_at_fraction: float | None = None
        self.jams_mm: dict[int, list[float]] = {}
        self.timeout_axes: set[int] = set()
        self.corruptions: list[tuple[str, str]] = []
        self.slow: dict[str, float] = {}  # command code -> extra firmware s, once
        self.answering = True

    def drop_reply(self, code: int = R_DONE, count: int = 1) -> None:
        """Do not send the next `count` reports with code `code` (R02 by default)."""
        self.drop.append((code, count))

    def garble_reply(self, code: int | None = None, count: int = 1) -> None:
        """Corrupt the next `count` lines with code `code` (any line when None) on the wire."""
        self.garble.append((code, count))

    def reset_mid_move(self, fraction: float = 0.5) -> None:
        """Reset the board when the next move has done `fraction` (0-1) of its stepping time."""
        if not 0.0 <= fraction <= 1.0:
            raise ValueError("fraction must be within 0..1")
        self.reset_at_fraction = fraction

    def stall_axis(self, axis: str, at_mm: float | None = None) -> None:
        """Jam `axis` at physical `at_mm` (the carriage's current place when None).

        With the axis's encoder enabled the firmware notices the missed steps (`R03 V31`-33
        after its retries); without, it steps on and its position is silently wrong.
        """
        index = P.AXIS_INDEX[axis]
        where = self._emulator.physical_position_mm[index] if at_mm is None else at_mm
        self.jams_mm.setdefault(index, []).append(where)

    def clear_stalls(self) -> None:
        """Remove every jam."""
        self.jams_mm.clear()

    def time_out_next_move(self, axis: str) -> None:
        """The next move of `axis` does not step (a hung driver): `R71`-73, then `R03 V2`."""
        self.timeout_axes.add(P.AXIS_INDEX[axis])

    def corrupt_input(self, old: str, new: str) -> None:
        """Line noise towards the board: the next line holding `old` is read with `new`."""
        self.corruptions.append((old, new))

    def slow_command(self, code: str, seconds: float) -> None:
        """The next `code` command (e.g. "F22", an EEPROM write) takes `seconds` firmware
        seconds longer; the input meanwhile waits in the buffer and is lost, as always."""
        if seconds < 0:
            raise ValueError("seconds must be >= 0")
        self.slow[code] = seconds

    def stop_answering(self) -> None:
        """The board hangs: input is ignored and nothing is sent until resume_answering()."""
        self.answering = False

    def resume_answering(self) -> None:
        """End stop_answering() (the board goes on from where it hung)."""
        self.answering = True

    def clear(self) -> None:
        """Remove every fault."""
        self.drop.clear()
        self.garble.clear()
        self.reset_at_fraction = None
        self.jams_mm.clear()
        self.timeout_axes.clear()
        self.corruptions.clear()
        self.slow.clear()
        self.answering = True

    def take(self, rules: list[tuple[int | None, int]] | list[tuple[int, int]], code: int
             ) -> bool:
        """Whether a rule of `rules` applies to a line with `code` (and use it up once)."""
        for n, (want, left) in enumerate(rules):
            if want is None or want == code:
                if left <= 1:
                    del rules[n]
                else:
                    rules[n] = (want, left - 1)
                return True
        return False

    def corrupted(self, line: str) -> str:
        """`line` as the board reads it (the first matching corrupt_input rule, used up)."""
        for n, (old, new) in enumerate(self.corruptions):
            if old in line:
                del self.corruptions[n]
                return line.replace(old, new, 1)
        return line


def garble(line: bytes) -> bytes:
    """The kind of damage line noise does: high bits set on two bytes, and a stray byte."""
    data = bytearray(line)
    for n in (1, 2):
        if n < len(data) - 2:
            data[n] |= 0x80
    data.insert(min(4, len(data) - 2), 0xFF)
    return bytes(data)
