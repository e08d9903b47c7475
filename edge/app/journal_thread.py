"""The journal's calls off the event loop: one thread, in order, so that its fsync
(synchronous=FULL) never holds up an e-stop."""

from __future__ import annotations

import asyncio
import concurrent.futures
import functools
import logging
from collections.abc import Callable
from typing import Any, TypeVar

from edge.app.journal import Journal

log = logging.getLogger(__name__)
T = TypeVar("T")


class JournalThread:
    """Runs calls on `journal` in one thread of its own, in the order they are made."""

    def __init__(self, journal: Journal) -> None:
        self.journal = journal
        self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="pp-journal")
        self._closed = False

    async def run(self, fn: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        """`fn(*args, **kwargs)` in the journal's thread; its result."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._pool, functools.partial(fn, *args, **kwargs))

    def soon(self, fn: Callable[..., Any], *args: Any) -> None:
        """Queue a call from synchronous code (kept in order with run()'s); a failure is
        logged. Nothing happens once the journal is closed."""
        if self.journal.closed or self._closed:
            return

        def done(future: concurrent.futures.Future[Any]) -> None:
            if future.exception() is not None:
                log.error("journal write failed: %s", future.exception())

        self._pool.submit(fn, *args).add_done_callback(done)

    async def close(self) -> None:
        """Close the journal after every queued call, then the thread."""
        await self.run(self.journal.close)
        self._closed = True
        self._pool.shutdown(wait=True)
