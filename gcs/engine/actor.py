"""The session's actor plumbing: the job queue and the one control thread that runs it.

Jobs run in submission order, except urgent ones (land, abort) which go ahead of every queued
job and cancel the queued normal ones (a take-off queued behind a landing must not run).
Thread-safe: any thread submits, the control thread takes. Every job's outcome is
observable: a job that fails is reported (``on_failure``, the session emits
``command_failed`` and logs it) whether or not a caller waits for its Future.

Waits (:meth:`ControlThread.wait`) are bounded by progress, not a constant: the caller gives
up only when the running job shows no sign of life for ``stall_timeout_s`` wall seconds.
"""

from __future__ import annotations

import itertools
import queue
import threading
import time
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


class ControlThread:
    """The control thread running a :class:`JobQueue`'s jobs one at a time.

    ``on_start(urgent)``: called on the control thread before each job runs (the session
    drops stale interrupts there); ``on_failure(name, exc)``: a job raised ``exc``;
    ``on_cancel(name, why)``: a queued job was cancelled; ``on_end()``: a job ended (any way);
    ``last_beat_wall()``: the
    ``time.monotonic()`` of the running job's last sign of life."""

    def __init__(
        self,
        *,
        on_start: Callable[[bool], None],
        on_failure: Callable[[str, BaseException], None],
        on_cancel: Callable[[str, str], None],
        last_beat_wall: Callable[[], float],
        stall_timeout_s: float,
        on_end: Callable[[], None] | None = None,
    ) -> None:
        self._jobs = JobQueue(on_cancel)
        self._on_end = on_end
        self.busy = self._jobs.busy  # set while a job runs
        self.closed = False  # no job is accepted once set
        self._on_start = on_start
        self._on_failure = on_failure
        self._last_beat_wall = last_beat_wall
        self.stall_timeout_s = float(stall_timeout_s)
        self._thread = threading.Thread(target=self._loop, name="gcs-control", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while (item := self._jobs.take()) is not None:
            urgent, fn, fut = item
            if not fut.set_running_or_notify_cancel():
                continue
            self.busy.set()
            self._on_start(urgent)
            try:
                fut.set_result(fn())
            except BaseException as exc:  # hand every failure to the caller, and report it
                self._on_failure(job_name(fn), exc)
                fut.set_exception(exc)
            finally:
                self.busy.clear()
                if self._on_end is not None:
                    self._on_end()

    def submit(self, fn: Job, *, urgent: bool = False) -> Future:
        """Queue ``fn``; its Future (SessionError at once if closed). ``urgent``: ahead of
        every queued job, which are cancelled."""
        fut: Future = Future()
        if self.closed:
            fut.set_exception(SessionError("session is closed"))
        else:
            self._jobs.put(fn, fut, urgent=urgent)
        return fut

    def call(self, fn: Job, timeout_s: float) -> Any:
        """Submit and wait at most ``timeout_s`` wall seconds (SessionError after that)."""
        fut = self.submit(fn)
        try:
            return fut.result(timeout=timeout_s)
        except TimeoutError:
            raise SessionError(f"{job_name(fn)} timed out after {timeout_s} s") from None

    def wait(self, fut: Future, what: str) -> Any:
        """Wait for ``fut`` while the control thread shows progress (a beat at least every
        ``stall_timeout_s`` wall seconds once the job runs); SessionError when it does not."""
        while True:
            try:
                return fut.result(timeout=0.25)
            except TimeoutError:
                if self.busy.is_set() and time.monotonic() - self._last_beat_wall() > (
                    self.stall_timeout_s
                ):
                    raise SessionError(
                        f"{what}: no progress for {self.stall_timeout_s:.0f} s (control thread "
                        "stuck); the vehicle's failsafe is in charge if it was streaming"
                    ) from None

    def stop(self, why: str, join_timeout_s: float = 5.0) -> None:
        """Refuse new jobs, cancel the queued ones (``why``), end the thread after the
        running job (waits at most ``join_timeout_s``)."""
        self.closed = True
        self._jobs.stop(why)
        self._thread.join(timeout=join_timeout_s)
