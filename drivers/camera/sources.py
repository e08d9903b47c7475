"""Overhead camera sources, chosen by a URL-like string (see `open_camera`).

    http://cam.local/snapshot.jpg   a network camera's snapshot URL (GET, one image)
    https://...                     the same over TLS
    dir:/srv/uploads                a folder the camera uploads into: the newest finished file
    opencv:0                        an OpenCV capture device (index) or opencv:/dev/video0
    twin                            the digital twin's rendered overhead view

A capture is refused with `CameraError` (a reason, never a crash of the caller and never an
old image in place of a new one) when the camera is unreachable, the newest file is older
than `max_age_s`, still being written, empty, or not a decodable image.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import os
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
PARTIAL_SUFFIXES = (".part", ".tmp", ".partial", ".crdownload", ".filepart", ".uploading")
MAX_IMAGE_BYTES = 64 * 1024 * 1024


class CameraError(Exception):
    """A capture that gave no usable fresh image; the message says why."""


@dataclass(frozen=True, eq=False)
class Capture:
    """One overhead image: 8-bit BGR pixels, when it was taken (UTC), and where it came from.

    `truth_labels`: the twin's exact label map (0 soil, catalog label id per type) at the
    image's size; None for real cameras.
    """

    image_bgr: np.ndarray
    taken_at: dt.datetime
    origin: str
    encoded: bytes | None = None
    suffix: str = ".png"
    truth_labels: np.ndarray | None = field(default=None, repr=False)


class CameraSource(Protocol):
    """What the application calls on an overhead camera."""

    name: str

    async def capture(self) -> Capture:
        """A fresh image, or CameraError with the reason."""
        ...

    def close(self) -> None:
        """Release the camera (idempotent)."""
        ...


def _utc_now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def decode_image(data: bytes, origin: str) -> np.ndarray:
    """Decode encoded image bytes to 8-bit BGR; CameraError naming `origin` when they are
    empty, truncated or not an image."""
    if not data:
        raise CameraError(f"{origin}: empty image (0 bytes)")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if image is None or image.size == 0:
        raise CameraError(f"{origin}: corrupt image ({len(data)} bytes that do not decode)")
    if _looks_truncated(data):
        raise CameraError(f"{origin}: truncated image (no end marker in {len(data)} bytes)")
    return image


def _looks_truncated(data: bytes) -> bool:
    """JPEGs end with FFD9 and PNGs with an IEND chunk; OpenCV decodes a cut-off file with
    grey fill, which must not pass as a picture of the garden."""
    if data[:2] == b"\xff\xd8":
        return b"\xff\xd9" not in data[-64:]
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return b"IEND" not in data[-16:]
    return False


class HttpSnapshotSource:
    """A network camera's snapshot URL: one GET per capture, `timeout_s` seconds at most.

    `auth`: (user, password) for HTTP basic authentication, or None.
    """

    def __init__(self, url: str, *, timeout_s: float = 10.0,
                 auth: tuple[str, str] | None = None,
                 now: Callable[[], dt.datetime] = _utc_now) -> None:
        self.url = url
        self.name = url
        self.timeout_s = timeout_s
        self.now = now
        self._opener = urllib.request.build_opener()
        if auth is not None:
            manager = urllib.request.HTTPPasswordMgrWithDefaultRealm()
            manager.add_password(None, url, auth[0], auth[1])
            self._opener.add_handler(urllib.request.HTTPBasicAuthHandler(manager))
        self._closed = False

    def _fetch(self) -> Capture:
        if self._closed:
            raise CameraError(f"{self.url}: camera closed")
        request = urllib.request.Request(self.url, headers={"Cache-Control": "no-cache"})
        try:
            with self._opener.open(request, timeout=self.timeout_s) as response:
                data = response.read(MAX_IMAGE_BYTES + 1)
                kind = response.headers.get_content_type()
        except urllib.error.HTTPError as exc:
            raise CameraError(f"{self.url}: HTTP {exc.code} {exc.reason}") from None
        except (urllib.error.URLError, OSError, TimeoutError) as exc:
            reason = getattr(exc, "reason", exc)
            raise CameraError(f"{self.url}: unreachable ({reason})") from None
        if len(data) > MAX_IMAGE_BYTES:
            raise CameraError(f"{self.url}: image larger than {MAX_IMAGE_BYTES} bytes")
        if kind.startswith("text/"):
            raise CameraError(f"{self.url}: the camera sent {kind}, not an image")
        image = decode_image(data, self.url)
        suffix = ".png" if data[:4] == b"\x89PNG" else ".jpg"
        return Capture(image, self.now(), self.url, data, suffix)

    async def capture(self) -> Capture:
        """GET the snapshot (in a worker thread) and decode it."""
        return await asyncio.to_thread(self._fetch)

    def close(self) -> None:
        """Nothing stays open between captures; later captures fail."""
        self._closed = True


class DirectorySource:
    """A folder the camera uploads into (FTP, SMB, scp): the newest finished image file.

    Partial uploads are ignored: hidden files, names ending in `.part`/`.tmp`/...,
    and files whose size or modification time still changes within `settle_s` seconds.
    A newest file older than `max_age_s` seconds (modification time) is stale: refused.
    """

    def __init__(self, folder: str | Path, *, max_age_s: float = 900.0, settle_s: float = 0.5,
                 now: Callable[[], float] = time.time) -> None:
        self.folder = Path(folder)
        self.name = f"dir:{self.folder}"
        self.max_age_s = max_age_s
        self.settle_s = settle_s
        self.now = now

    def _candidates(self) -> list[tuple[float, Path]]:
        try:
            entries = list(os.scandir(self.folder))
        except OSError as exc:
            raise CameraError(f"{self.name}: cannot read the folder ({exc.strerror})") from None
        found = []
        for entry in entries:
            name = entry.name
            lower = name.lower()
            if name.startswith((".", "~")) or lower.endswith(PARTIAL_SUFFIXES):
                continue
            if not lower.endswith(IMAGE_SUFFIXES):
                continue
            try:
                if not entry.is_file():
                    continue
                found.append((entry.stat().st_mtime, Path(entry.path)))
            except OSError:
                continue  # removed while listing
        return sorted(found, reverse=True)

    def _read_newest(self) -> Capture:
        candidates = self._candidates()
        if not candidates:
            raise CameraError(f"{self.name}: no image in the folder")
        mtime, path = candidates[0]
        age_s = self.now() - mtime
        if age_s > self.max_age_s:
            raise CameraError(f"{self.name}: newest image {path.name} is stale "
                              f"({age_s:.0f} s old, more than {self.max_age_s:.0f} s)")
        try:
            before = path.stat()
            if self.settle_s > 0 and self.now() - before.st_mtime < self.settle_s:
                time.sleep(self.settle_s)
            data = path.read_bytes()
            after = path.stat()
        except OSError as exc:
            raise CameraError(f"{self.name}: cannot read {path.name} ({exc.strerror})") from None
        if (before.st_size, before.st_mtime_ns) != (after.st_size, after.st_mtime_ns):
            raise CameraError(f"{self.name}: {path.name} is still being written")
        image = decode_image(data, f"{self.name}/{path.name}")
        taken = dt.datetime.fromtimestamp(after.st_mtime, dt.UTC)
        return Capture(image, taken, str(path), data, path.suffix.lower())

    async def capture(self) -> Capture:
        """The newest finished image of the folder (read in a worker thread)."""
        return await asyncio.to_thread(self._read_newest)

    def close(self) -> None:
        """Nothing to release."""


class OpenCVSource:
    """An OpenCV capture device (`opencv:0`, `opencv:/dev/video0`, or a video file path).

    The device is opened for each capture and released after it; `warmup_frames` frames are
    read and dropped first (auto exposure settles, buffered old frames are flushed).
    """

    def __init__(self, device: int | str, *, warmup_frames: int = 5,
                 now: Callable[[], dt.datetime] = _utc_now) -> None:
        self.device = device
        self.name = f"opencv:{device}"
        self.warmup_frames = warmup_frames
        self.now = now
        self._lock = threading.Lock()

    def _grab(self) -> Capture:
        with self._lock:
            cap = cv2.VideoCapture(self.device)
            try:
                if not cap.isOpened():
                    raise CameraError(f"{self.name}: cannot open the capture device")
                frame: Any = None
                for _ in range(self.warmup_frames + 1):
                    ok, frame = cap.read()
                    if not ok:
                        raise CameraError(f"{self.name}: the device gave no frame")
            finally:
                cap.release()
        if frame is None or frame.ndim != 3 or frame.dtype != np.uint8:
            raise CameraError(f"{self.name}: not an 8-bit colour frame")
        ok, encoded = cv2.imencode(".png", frame)
        return Capture(frame, self.now(), self.name, encoded.tobytes() if ok else None, ".png")

    async def capture(self) -> Capture:
        """One frame after the warm-up (in a worker thread)."""
        return await asyncio.to_thread(self._grab)

    def close(self) -> None:
        """The device is released after every capture already."""


class TwinSource:
    """A digital twin's camera: `render()` returns (image_bgr, labels or None) of the
    simulated garden now (the overhead view, or an on-board view); it runs in a worker
    thread (rendering is heavy)."""

    def __init__(self, render: Callable[[], tuple[np.ndarray, np.ndarray | None]], *,
                 now: Callable[[], dt.datetime] = _utc_now, encode: bool = True) -> None:
        self.render = render
        self.encode = encode  # a PNG for the archive (on-board views are not archived)
        self.name = "twin"
        self.now = now
        self._closed = False

    def _shoot(self) -> Capture:
        if self._closed:
            raise CameraError("twin: camera closed")
        image, labels = self.render()
        if image is None or image.ndim != 3 or image.dtype != np.uint8:
            raise CameraError("twin: the renderer gave no 8-bit colour image")
        data = None
        if self.encode:
            ok, encoded = cv2.imencode(".png", image)
            data = encoded.tobytes() if ok else None
        return Capture(image, self.now(), "twin", data, ".png", truth_labels=labels)

    async def capture(self) -> Capture:
        """Render the twin's garden now."""
        return await asyncio.to_thread(self._shoot)

    def close(self) -> None:
        """Later captures fail."""
        self._closed = True


def open_camera(spec: str, *, timeout_s: float = 10.0, max_age_s: float = 900.0,
                auth: tuple[str, str] | None = None,
                twin_render: Callable[[], tuple[np.ndarray, np.ndarray | None]] | None = None,
                now: Callable[[], dt.datetime] = _utc_now) -> CameraSource:
    """The camera source `spec` names (see the module docstring); ValueError for a bad spec."""
    if spec.startswith(("http://", "https://")):
        return HttpSnapshotSource(spec, timeout_s=timeout_s, auth=auth, now=now)
    if spec.startswith("dir:"):
        folder = spec[len("dir:"):]
        if not folder:
            raise ValueError("camera 'dir:' needs a folder, e.g. dir:/srv/camera")
        return DirectorySource(folder, max_age_s=max_age_s)
    if spec.startswith("opencv:"):
        device = spec[len("opencv:"):]
        if not device:
            raise ValueError("camera 'opencv:' needs a device index or path, e.g. opencv:0")
        return OpenCVSource(int(device) if device.isdigit() else device, now=now)
    if spec == "twin":
        if twin_render is None:
            raise ValueError("camera 'twin' needs the twin's renderer")
        return TwinSource(twin_render, now=now)
    raise ValueError(f"unknown camera {spec!r}: use http://..., dir:/path, opencv:N or twin")
