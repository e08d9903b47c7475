"""The one worker thread for heavy jobs (ONNX, OpenCV, the simulator), watched for stalls."""

from __future__ import annotations

import asyncio
import concurrent.futures
import threading
import time
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


class Worker:
    """One worker thread for heavy jobs, with the running job's name and start time."""

    def __init__(self) -> None:
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="pp-worker")
        self.job: str | None = None
        self.job_started: float | None = None  # time.monotonic()
        self._lock = threading.Lock()

    async def run(self, name: str, fn: Callable[..., T], *args: Any) -> T:
        """Run `fn(*args)` in the worker thread; the loop stays free meanwhile."""
        def wrapped() -> T:
            with self._lock:
                self.job, self.job_started = name, time.monotonic()
            try:
                return fn(*args)
            finally:
                with self._lock:
                    self.job, self.job_started = None, None

        return await asyncio.get_running_loop().run_in_executor(self._pool, wrapped)

    def busy_for_s(self) -> tuple[str, float] | None:
        """(job, seconds it has run) for the job in progress."""
        with self._lock:
            if self.job is None or self.job_started is None:
                return None
            return self.job, time.monotonic() - self.job_started

    def close(self) -> None:
        """Stop taking jobs (a running one finishes in its thread)."""
        self._pool.shutdown(wait=False, cancel_futures=True)
