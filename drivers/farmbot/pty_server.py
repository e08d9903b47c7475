"""Serve a FirmwareEmulator on a pseudo-terminal, so that anything that opens serial ports
(the link, `python -m serial.tools.miniterm`, FarmBot OS tools) talks to it as to a board.

The slave side is put in raw mode (no echo, no CR/LF translation) and kept open by the
server, so that the master never reads EIO while no host has the port open. Output sent
while nobody reads is lost once the kernel's buffer is full, as it would be on a UART.

`link_path` gives a stable name (like /dev/serial/by-id/...): a symlink to the current
slave, which `unplug()` removes and `replug()` points at a new pty. That is how tests pull
the USB cable out and plug it in again.

Every open of the slave by a host is seen (inotify, Linux) and told to the emulator
(`FirmwareEmulator.host_opened()`), which reboots when it models a Mega's DTR auto-reset
(`reset_on_open`).

Example::

    async with PtyServer(FirmwareEmulator(time_scale=100)) as server:
        print(server.path)   # /dev/pts/N: open it at any baud rate
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import ctypes
import logging
import os
import struct
import sys
import threading
import tty
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from drivers.farmbot.emulator import FirmwareEmulator

log = logging.getLogger(__name__)
T = TypeVar("T")
READ_CHUNK = 4096
IN_OPEN = 0x20
_EVENT = struct.Struct("iIII")  # wd, mask, cookie, len (then len bytes of name)


class OpenWatch:
    """Calls `on_open()` each time a process opens the file at `path` (Linux inotify).

    On other systems it watches nothing (`active` is False)."""

    def __init__(self, path: str, on_open: Callable[[], None],
                 loop: asyncio.AbstractEventLoop) -> None:
        self._on_open = on_open
        self._loop = loop
        self._fd: int | None = None
        if not sys.platform.startswith("linux"):
            return
        libc = ctypes.CDLL(None, use_errno=True)
        fd = libc.inotify_init1(os.O_NONBLOCK | os.O_CLOEXEC)
        if fd < 0:
            log.warning("inotify unavailable (errno %d): opens of %s are not seen",
                        ctypes.get_errno(), path)
            return
        if libc.inotify_add_watch(fd, os.fsencode(path), IN_OPEN) < 0:
            log.warning("cannot watch %s (errno %d): its opens are not seen", path,
                        ctypes.get_errno())
            os.close(fd)
            return
        self._fd = fd
        loop.add_reader(fd, self._readable)

    @property
    def active(self) -> bool:
        """Whether opens are being watched."""
        return self._fd is not None

    def _readable(self) -> None:
        if self._fd is None:
            return
        try:
            data = os.read(self._fd, READ_CHUNK)
        except (BlockingIOError, InterruptedError):
            return
        offset = 0
        while offset + _EVENT.size <= len(data):
            _, mask, _, length = _EVENT.unpack_from(data, offset)
            offset += _EVENT.size + length
            if mask & IN_OPEN:
                self._on_open()

    def close(self) -> None:
        """Stop watching."""
        if self._fd is not None:
            self._loop.remove_reader(self._fd)
            os.close(self._fd)
            self._fd = None


class PtyServer:
    """One emulator on one pty (a new pty after each replug)."""

    def __init__(
        self, emulator: FirmwareEmulator, *, link_path: str | os.PathLike[str] | None = None
    ) -> None:
        self.emulator = emulator
        self.link_path = Path(link_path) if link_path is not None else None
        self._master: int | None = None
        self._slave: int | None = None
        self._device: str | None = None
        self._opens: OpenWatch | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._started = False
        self.bytes_dropped = 0

    @property
    def path(self) -> str:
        """What a host should open: the stable link if there is one, else the slave device."""
        if self.link_path is not None:
            return str(self.link_path)
        if self._device is None:
            raise RuntimeError("the pty server is not started")
        return self._device

    @property
    def device_path(self) -> str | None:
        """The current slave device (/dev/pts/N), None while unplugged."""
        return self._device

    @property
    def plugged(self) -> bool:
        """Whether the pty exists (the cable is in)."""
        return self._master is not None

    async def start(self) -> str:
        """Open the pty, power the emulator on (it boots and prints its banner); the path."""
        self._loop = asyncio.get_running_loop()
        self._open()
        self.emulator.connect_output(self._send)
        await self.emulator.start()
        self._started = True
        return self.path

    async def stop(self) -> None:
        """Power the emulator off and close the pty."""
        self.unplug()
        if self._started:
            await self.emulator.stop()
            self._started = False
        self.emulator.connect_output(None)

    def unplug(self) -> None:
        """Pull the cable: the pty (and the link, if any) disappears; the host's reads fail.

        The board keeps running (a Farmduino is powered by the bot, not by USB).
        """
        if self._master is None:
            return
        assert self._loop is not None
        self._loop.remove_reader(self._master)
        if self._opens is not None:
            self._opens.close()
            self._opens = None
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        self._device = None
        if self.link_path is not None:
            with contextlib.suppress(FileNotFoundError):
                self.link_path.unlink()

    async def replug(self, *, reset: bool = False) -> str:
        """Plug the cable in again (a new pty); `reset` also reboots the board. The path."""
        if self._master is None:
            self._open()
        if reset:
            self.emulator.reset()
        return self.path

    def inject(self, data: bytes) -> None:
        """Write raw bytes to the host, outside the emulator (line noise, a second talker)."""
        self._send(data)

    def _open(self) -> None:
        assert self._loop is not None
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._device = os.ttyname(slave)
        self._loop.add_reader(master, self._readable)
        self._opens = OpenWatch(self._device, self.emulator.host_opened, self._loop)
        if self.link_path is not None:
            tmp = self.link_path.with_name(self.link_path.name + ".new")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            os.symlink(self._device, tmp)
            os.replace(tmp, self.link_path)
        log.info("emulator on %s", self.path)

    def _readable(self) -> None:
        if self._master is None:
            return
        try:
            data = os.read(self._master, READ_CHUNK)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            log.debug("pty read: %s", exc)
            return
        if data:
            self.emulator.feed(data)

    def _send(self, data: bytes) -> None:
        if self._master is None:
            self.bytes_dropped += len(data)
            return
        try:
            written = os.write(self._master, data)
        except (BlockingIOError, InterruptedError):
            written = 0
        except OSError as exc:
            log.debug("pty write: %s", exc)
            written = 0
        if written < len(data):
            self.bytes_dropped += len(data) - written
            log.debug("no one reads the pty: %d bytes lost", len(data) - written)

    async def __aenter__(self) -> PtyServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()


class EmulatorThread:
    """An emulator on a pty, run in its own thread and event loop, for synchronous callers.

    Example::

        with EmulatorThread(FirmwareEmulator(time_scale=100)) as board:
            port = board.path
            board.call(board.emulator.faults.drop_reply)

    `call(fn, *args)` runs `fn` in the emulator's loop (awaiting it if it is a coroutine
    function) and returns its result: use it for every emulator method and hook set-up.
    """

    def __init__(
        self, emulator: FirmwareEmulator, *, link_path: str | os.PathLike[str] | None = None
    ) -> None:
        self.emulator = emulator
        self.server = PtyServer(emulator, link_path=link_path)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stopped: asyncio.Event | None = None

    @property
    def path(self) -> str:
        """What a host should open."""
        return self.server.path

    def start(self, timeout_s: float = 10.0) -> str:
        """Start the thread, open the pty and boot the emulator; returns the path."""
        ready: concurrent.futures.Future[str] = concurrent.futures.Future()
        self._thread = threading.Thread(
            target=self._main, args=(ready,), name="farmbot-emulator", daemon=True
        )
        self._thread.start()
        return ready.result(timeout=timeout_s)

    def _main(self, ready: concurrent.futures.Future[str]) -> None:
        async def run() -> None:
            self._loop = asyncio.get_running_loop()
            self._stopped = asyncio.Event()
            try:
                path = await self.server.start()
            except BaseException as exc:
                ready.set_exception(exc)
                raise
            ready.set_result(path)
            await self._stopped.wait()
            await self.server.stop()

        asyncio.run(run())

    def call(self, fn: Callable[..., Any], *args: Any, timeout_s: float = 10.0) -> Any:
        """Run `fn(*args)` in the emulator's loop and return its result."""
        if self._loop is None:
            raise RuntimeError("the emulator thread is not started")

        async def invoke() -> Any:
            result = fn(*args)
            if asyncio.iscoroutine(result):
                result = await result
            return result

        return asyncio.run_coroutine_threadsafe(invoke(), self._loop).result(timeout_s)

    def stop(self, timeout_s: float = 10.0) -> None:
        """Stop the emulator and the thread."""
        if self._loop is not None and self._stopped is not None:
            self._loop.call_soon_threadsafe(self._stopped.set)
        if self._thread is not None:
            self._thread.join(timeout_s)
        self._thread = None
        self._loop = None

    def __enter__(self) -> EmulatorThread:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
