"""Fixtures for the FarmBot link tests: the real firmware transcript, an emulator wired to
an in-memory capture, and an emulator served on a real pty with a link connected to it."""

from __future__ import annotations

import asyncio
import contextlib
import re
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from drivers.farmbot import params as P
from drivers.farmbot.emulator import FirmwareEmulator
from drivers.farmbot.link import FarmbotLink, LinkConfig, LinkState
from drivers.farmbot.pty_server import PtyServer

DATA = Path(__file__).parent / "data"
TRANSCRIPT = DATA / "firmware-transcript-6.6.23.txt"
TIME_SCALE = 100.0  # firmware time runs 100x real time in these tests
_LINE = re.compile(r"\[\s*([\d.]+)\] (<<|>>|##) ?(.*)$")


@dataclass(frozen=True)
class TranscriptLine:
    """One line of the transcript: time (s), direction ("<<" firmware, ">>" host), text."""

    t_s: float
    direction: str
    text: str


def read_transcript() -> list[TranscriptLine]:
    """The transcript of the real firmware 6.6.23, without its notes (##)."""
    lines = []
    for raw in TRANSCRIPT.read_text(encoding="ascii").splitlines():
        match = _LINE.match(raw)
        assert match, f"unexpected transcript line {raw!r}"
        t, direction, text = match.groups()
        if direction != "##":
            lines.append(TranscriptLine(float(t), direction, text))
    return lines


@pytest.fixture(scope="session")
def transcript() -> list[TranscriptLine]:
    return read_transcript()


@dataclass
class Wire:
    """An emulator with its output captured in memory (no transport)."""

    emulator: FirmwareEmulator
    data: bytearray = field(default_factory=bytearray)

    def lines(self) -> list[str]:
        """Every complete line sent so far, without CR LF."""
        text = self.data.decode("ascii", "replace")
        return text.split("\r\n")[:-1]

    def mark(self) -> int:
        """A position in the output, for lines_since()."""
        return len(self.lines())

    def lines_since(self, mark: int) -> list[str]:
        return self.lines()[mark:]

    async def until(self, predicate: Callable[[list[str]], bool], timeout_s: float = 5.0,
                    since: int = 0) -> list[str]:
        """Wait until predicate(lines since `since`) holds; those lines."""
        async def poll() -> list[str]:
            while not predicate(self.lines_since(since)):
                await asyncio.sleep(0.002)
            return self.lines_since(since)

        return await asyncio.wait_for(poll(), timeout_s)

    async def command(self, line: str, timeout_s: float = 5.0) -> list[str]:
        """Send `line` (LF added) and return the lines up to its R02 / R03 / R09 / R87 / R88."""
        mark = self.mark()
        tag = re.search(r"Q(\d+)", line)
        q = tag.group(1) if tag else "0"
        ends = {f"R02 Q{q}", f"R09 Q{q}", f"R87 Q{q}", f"R88 Q{q}"}

        def done(lines: list[str]) -> bool:
            return any(x in ends or (x.startswith("R03 ") and x.endswith(f" Q{q}")) for x in lines)

        self.emulator.feed(line.encode("ascii") + b"\n")
        lines = await self.until(done, timeout_s, since=mark)
        for n, x in enumerate(lines):
            if x in ends or (x.startswith("R03 ") and x.endswith(f" Q{q}")):
                return lines[: n + 1]
        raise AssertionError("unreachable")


async def booted(emulator: FirmwareEmulator) -> None:
    async def poll() -> None:
        while not emulator.booted:
            await asyncio.sleep(0.002)

    await asyncio.wait_for(poll(), 5.0)


@contextlib.asynccontextmanager
async def running(emulator: FirmwareEmulator) -> AsyncIterator[Wire]:
    """`emulator` started, booted and captured on a Wire; stopped afterwards."""
    captured = Wire(emulator)
    emulator.connect_output(captured.data.extend)
    await emulator.start()
    await booted(emulator)
    try:
        yield captured
    finally:
        await emulator.stop()


@pytest.fixture
async def wire() -> AsyncIterator[Wire]:
    """A booted emulator at TIME_SCALE with a long heartbeat period (no interleaving)."""
    async with running(FirmwareEmulator(time_scale=TIME_SCALE, heartbeat_s=1e6)) as captured:
        yield captured


@pytest.fixture
async def beating() -> AsyncIterator[Wire]:
    """A booted emulator at TIME_SCALE with the real 5 s idle report."""
    async with running(FirmwareEmulator(time_scale=TIME_SCALE)) as captured:
        yield captured


async def configured(wire: Wire, values: dict[int, int] | None = None) -> None:
    """Upload `values` and CONFIG_OK through the wire."""
    for n, (pid, value) in enumerate(sorted((values or {}).items()), start=100):
        assert (await wire.command(f"F22 P{pid} V{value} Q{n}"))[-1] == f"R02 Q{n}"
    assert (await wire.command("F22 P2 V1 Q99"))[-1] == "R02 Q99"


@dataclass
class Bench:
    """An emulator on a real pty (with a stable symlink), and links made to it."""

    emulator: FirmwareEmulator
    server: PtyServer
    links: list[FarmbotLink] = field(default_factory=list)

    @property
    def port(self) -> str:
        return f"serial://{self.server.path}"

    def config(self, **overrides: object) -> LinkConfig:
        """A link configuration for this bench: encoders on, fast timeouts."""
        options: dict[str, object] = {
            "parameters": dict(P.GENESIS_ENCODERS),
            "home_at_start": ("z", "y", "x"),
            "time_scale": self.emulator.time_scale,
            "first_line_timeout_s": 0.3,
            "command_timeout_s": 0.5,
            "move_margin_s": 1.0,
            "reconnect_min_s": 0.05,
            "reconnect_max_s": 0.2,
            "stop_timeout_s": 0.3,
            "estop_retry_s": 0.05,
        }
        options.update(overrides)
        return LinkConfig(self.port, **options)  # type: ignore[arg-type]

    async def link(self, **overrides: object) -> FarmbotLink:
        """A started link (READY) with config(**overrides)."""
        link = FarmbotLink(self.config(**overrides))
        self.links.append(link)
        await link.start(timeout_s=10.0)
        return link

    def received_since(self, mark: int) -> list[str]:
        """Command lines the emulator read after `mark` (= len(emulator.received) then)."""
        return self.emulator.received[mark:]


async def wait_state(link: FarmbotLink, *states: LinkState, timeout_s: float = 10.0) -> None:
    """Wait until the link is in one of `states`."""
    async def poll() -> None:
        while link.state not in states:
            await asyncio.sleep(0.005)

    await asyncio.wait_for(poll(), timeout_s)


async def wait_for(predicate: Callable[[], bool], timeout_s: float = 10.0) -> None:
    """Wait until predicate() is true."""
    async def poll() -> None:
        while not predicate():
            await asyncio.sleep(0.002)

    await asyncio.wait_for(poll(), timeout_s)


@pytest.fixture
async def bench(tmp_path: Path) -> AsyncIterator[Bench]:
    """An emulator at TIME_SCALE on a pty linked as tmp_path/ttyFARMBOT."""
    emulator = FirmwareEmulator(time_scale=TIME_SCALE)
    server = PtyServer(emulator, link_path=tmp_path / "ttyFARMBOT")
    await server.start()
    made = Bench(emulator, server)
    yield made
    for link in made.links:
        await link.close()
    await server.stop()
