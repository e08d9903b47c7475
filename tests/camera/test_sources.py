"""Overhead camera sources: an HTTP snapshot server on loopback, an upload folder, an OpenCV
capture of a video file, the twin; stale, partial, corrupt and unreachable images."""

from __future__ import annotations

import http.server
import os
import threading
import time
import typing
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from drivers.camera import (
    CameraError,
    DirectorySource,
    HttpSnapshotSource,
    OpenCVSource,
    TwinSource,
    open_camera,
)


def picture(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)


def jpeg(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".jpg", image)
    assert ok
    return data.tobytes()


class Snapshots(http.server.BaseHTTPRequestHandler):
    """GET /ok.jpg, /corrupt.jpg, /truncated.jpg, /text; 404 otherwise."""

    bodies: typing.ClassVar[dict[str, tuple[str, bytes]]] = {}

    def do_GET(self) -> None:
        found = self.bodies.get(self.path)
        if found is None:
            self.send_error(404, "no such snapshot")
            return
        kind, body = found
        self.send_response(200)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args: object) -> None:
        """Quiet."""


@pytest.fixture
def server() -> Iterator[str]:
    good = jpeg(picture())
    Snapshots.bodies = {
        "/ok.jpg": ("image/jpeg", good),
        "/corrupt.jpg": ("image/jpeg", b"\xff\xd8\xff\xe0garbage"),
        "/truncated.jpg": ("image/jpeg", good[: len(good) // 2]),
        "/text": ("text/html", b"<html>login</html>"),
    }
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Snapshots)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()
    httpd.server_close()


async def test_http_snapshot(server: str) -> None:
    source = open_camera(f"{server}/ok.jpg", timeout_s=5)
    assert isinstance(source, HttpSnapshotSource)
    capture = await source.capture()
    assert capture.image_bgr.shape == (48, 64, 3) and capture.suffix == ".jpg"
    assert capture.taken_at.tzinfo is not None
    for path, reason in (("/corrupt.jpg", "corrupt image"), ("/truncated.jpg", "truncated"),
                         ("/text", "not an image"), ("/missing.jpg", "HTTP 404")):
        with pytest.raises(CameraError, match=reason):
            await HttpSnapshotSource(server + path, timeout_s=5).capture()
    source.close()
    with pytest.raises(CameraError, match="closed"):
        await source.capture()


async def test_http_unreachable() -> None:
    import socket

    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    with pytest.raises(CameraError, match="unreachable"):
        await HttpSnapshotSource(f"http://127.0.0.1:{port}/snap.jpg", timeout_s=2).capture()


async def test_folder_takes_the_newest_finished_file(tmp_path: Path) -> None:
    source = DirectorySource(tmp_path, max_age_s=600, settle_s=0.0)
    with pytest.raises(CameraError, match="no image"):
        await source.capture()
    old, new = tmp_path / "a.jpg", tmp_path / "b.jpg"
    old.write_bytes(jpeg(picture(1)))
    new.write_bytes(jpeg(picture(2)))
    now = time.time()
    os.utime(old, (now - 100, now - 100))
    os.utime(new, (now - 50, now - 50))
    (tmp_path / "c.jpg.part").write_bytes(b"\xff\xd8 half an upload")
    (tmp_path / ".d.jpg").write_bytes(b"\xff\xd8 hidden upload")
    (tmp_path / "notes.txt").write_text("not an image")
    capture = await source.capture()
    assert capture.origin == str(new)
    assert np.array_equal(capture.image_bgr, cv2.imdecode(np.frombuffer(new.read_bytes(),
                                                                         np.uint8), 1))


async def test_folder_refuses_stale_corrupt_and_growing_files(tmp_path: Path) -> None:
    image = tmp_path / "cam.jpg"
    image.write_bytes(jpeg(picture()))
    stale = time.time() - 3600
    os.utime(image, (stale, stale))
    with pytest.raises(CameraError, match="stale"):
        await DirectorySource(tmp_path, max_age_s=600, settle_s=0.0).capture()
    broken = tmp_path / "cam2.jpg"
    broken.write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    with pytest.raises(CameraError, match="corrupt image"):
        await DirectorySource(tmp_path, max_age_s=600, settle_s=0.0).capture()
    empty = tmp_path / "cam3.png"
    empty.write_bytes(b"")
    with pytest.raises(CameraError, match="empty image"):
        await DirectorySource(tmp_path, max_age_s=600, settle_s=0.0).capture()
    growing = tmp_path / "cam4.jpg"
    data = jpeg(picture())
    growing.write_bytes(data[:100])
    source = DirectorySource(tmp_path, max_age_s=600, settle_s=0.3)

    def keep_writing() -> None:
        time.sleep(0.1)
        with growing.open("ab") as f:
            f.write(data[100:])

    writer = threading.Thread(target=keep_writing)
    writer.start()
    with pytest.raises(CameraError, match="still being written"):
        await source.capture()
    writer.join()


async def test_opencv_capture_of_a_video_file(tmp_path: Path) -> None:
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 5, (64, 48))
    assert writer.isOpened()
    for i in range(8):
        writer.write(picture(i))
    writer.release()
    source = open_camera(f"opencv:{path}")
    assert isinstance(source, OpenCVSource)
    capture = await source.capture()
    assert capture.image_bgr.shape == (48, 64, 3)
    with pytest.raises(CameraError, match="cannot open"):
        await OpenCVSource(str(tmp_path / "missing.avi")).capture()


async def test_twin_and_bad_specs() -> None:
    labels = np.zeros((48, 64), np.uint8)
    source = open_camera("twin", twin_render=lambda: (picture(), labels))
    assert isinstance(source, TwinSource)
    capture = await source.capture()
    assert capture.truth_labels is labels and capture.encoded
    source.close()
    with pytest.raises(CameraError):
        await source.capture()
    for spec in ("ftp://x", "dir:", "opencv:", "twin"):
        with pytest.raises(ValueError):
            open_camera(spec)
