"""The session's job queue: operator commands wait here for the one control thread.

Jobs run in submission order, except urgent ones (land, abort) which go ahead of every queued
job and cancel the queued normal ones (a take-off queued behind a landing must not run).
Thread-safe: any thread submits, the control thread takes.
"""

from __future__ import annotations

import itertools
import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from gcs.engine.types import SessionError

_STOP, _URGENT, _NORMAL = -1, 0, 1
Job = Callable[[], Any]


def job_name(fn: Job | None) -> str:
    """The command a job runs, for messages ('mission' for ``_do_mission``)."""
    return str(getattr(fn, "__name__", "command")).removeprefix("_do_")


class JobQueue:
    """Priority job queue; ``on_cancel(name, why)`` is told of each cancelled job."""

    def __init__(self, on_cancel: Callable[[str, str], None]) -> None:
        self._q: queue.PriorityQueue[tuple[int, int, Job | None, Future | None]] = (
            queue.PriorityQueue()
        )
        self._seq = itertools.count()
        self._lock = threading.Lock()
        self._on_cancel = on_cancel
        self.busy = threading.Event()  # set while the control thread runs a job

    def put(self, fn: Job, fut: Future, *, urgent: bool = False) -> None:
        with self._lock:
            if urgent:
                self.cancel_queued(f"cancelled: {job_name(fn)} first")
            self._q.put((_URGENT if urgent else _NORMAL, next(self._seq), fn, fut))

    def stop(self, why: str) -> None:
        """Cancel the queued jobs and make :meth:`take` return None next."""
        with self._lock:
            self.cancel_queued(why)
            self._q.put((_STOP, next(self._seq), None, None))

    def take(self) -> tuple[bool, Job, Future] | None:
        """Block for the next job: (urgent, fn, future), or None once stopped."""
        prio, _seq, fn, fut = self._q.get()
        if fn is None or fut is None:
            return None
        return prio == _URGENT, fn, fut

    def cancel_queued(self, why: str) -> None:
        """Cancel every queued normal job; its Future gets SessionError(why)."""
        keep = []
        while True:
            try:
                item = self._q.get_nowait()
            except queue.Empty:
                break
            prio, _seq, fn, fut = item
            if prio == _NORMAL and fut is not None and fut.set_running_or_notify_cancel():
                fut.set_exception(SessionError(why))
                self._on_cancel(job_name(fn), why)
            else:
                keep.append(item)
        for item in keep:
            self._q.put(item)
