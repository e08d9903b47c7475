"""Overhead camera sources: an HTTP snapshot URL, an upload folder, an OpenCV device, the twin.

    source = open_camera("dir:/srv/camera/uploads", max_age_s=900)
    capture = await source.capture()          # Capture: image_bgr, taken_at (UTC), origin
    source.close()

Every source returns a fresh, decoded 8-bit BGR image or raises `CameraError` with a
reason (unreachable, stale, corrupt, empty, partial); none ever hands back an old image in
place of a new one. `capture()` does its blocking work in a worker thread.
"""

from drivers.camera.sources import (
    CameraError,
    CameraSource,
    Capture,
    DirectorySource,
    HttpSnapshotSource,
    OpenCVSource,
    TwinSource,
    decode_image,
    open_camera,
)

__all__ = [
    "CameraError",
    "CameraSource",
    "Capture",
    "DirectorySource",
    "HttpSnapshotSource",
    "OpenCVSource",
    "TwinSource",
    "decode_image",
    "open_camera",
]
