"""Record files that never raise on write: a record written on a disk that fills, or on a
file system gone read-only, keeps everything written before, ends at its last complete write
and says where it stopped. The writer is never the reason a flight (the station's control
loop, the vehicle's loop) dies.

- :class:`GuardedFile`: a binary file written through ``os.write`` (no user-space buffer: a
  killed process leaves every complete write on disk). A write is whole or not at all: one
  that fails part-way (ENOSPC after a short write) is cut back with ``ftruncate`` to the end
  of the last complete one, so a line-oriented file never ends in a torn line. After the
  first failure the file takes no more writes (they are dropped and counted): a later write
  that fits would leave a hole in the middle of the record.
- :class:`WriteWatch`: the failures of the files sharing it (one run directory): the first
  (file, error, the owner's clock then), the files that failed, the writes dropped.
- :func:`write_atomic`: a whole file (summary.json) through a temporary file and a rename:
  the old file or the new one, never a torn one; on failure the temporary file is removed.
- :func:`simulated_full_disk`: the fault for tests (documented in docs/flight-engine.md):
  the guarded files opened under a directory while it is active share a capacity in bytes;
  the write that would pass it writes what fits, then fails with ENOSPC, as a full disk does.
"""

from __future__ import annotations

import contextlib
import errno
import os
import threading
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class WriteFailure:
    """The first write a file refused: the file's name, the OS error's text and the watch's
    clock then (the station: the latest vehicle time in s; None when unknown)."""

    file: str
    error: str
    at_s: float | None

    def as_dict(self) -> dict[str, Any]:
        return {"file": self.file, "error": self.error, "t_vehicle_s": self.at_s}


class WriteWatch:
    """What failed among the files sharing this watch (thread-safe). ``clock`` gives the
    owner's time for a failure (the station's latest vehicle time, s)."""

    def __init__(self, clock: Callable[[], float | None] | None = None) -> None:
        self._clock = clock or (lambda: None)
        self._lock = threading.Lock()
        self.first: WriteFailure | None = None
        self.failed_files: list[str] = []
        self.dropped_writes = 0

    @property
    def complete(self) -> bool:
        """No write failed (every file holds all that was given to it)."""
        with self._lock:
            return self.first is None

    def failed(self, name: str, exc: OSError) -> None:
        """Note that the file ``name`` refused a write with ``exc``."""
        failure = WriteFailure(name, _error_text(exc), self._clock())
        with self._lock:
            if self.first is None:
                self.first = failure
            if name not in self.failed_files:
                self.failed_files.append(name)

    def dropped(self) -> None:
        """Count a write not made because its file had already failed."""
        with self._lock:
            self.dropped_writes += 1

    def as_dict(self) -> dict[str, Any]:
        """summary.json's ``record`` section: ``complete``, ``first_failure`` (file, error,
        t_vehicle_s; None), ``failed_files``, ``dropped_writes``."""
        with self._lock:
            return {
                "complete": self.first is None,
                "first_failure": None if self.first is None else self.first.as_dict(),
                "failed_files": list(self.failed_files),
                "dropped_writes": int(self.dropped_writes),
            }


def _error_text(exc: OSError) -> str:
    if exc.errno is not None:
        return f"[Errno {exc.errno}] {exc.strerror or os.strerror(exc.errno)}"
    return str(exc)


class _Capacity:
    """A simulated disk's free bytes, shared by the files opened under its directory (only
    those named in ``names`` when given)."""

    def __init__(self, directory: Path, capacity_bytes: int,
                 names: frozenset[str] | None) -> None:
        self.directory = directory
        self.free = int(capacity_bytes)
        self.names = names
        self.lock = threading.Lock()

    def covers(self, path: Path) -> bool:
        return path.is_relative_to(self.directory) and (
            self.names is None or path.name in self.names)

    def take(self, n: int) -> int:
        """Bytes of an ``n``-byte write that fit (all of them, or what is left)."""
        with self.lock:
            k = min(n, max(self.free, 0))
            self.free -= k
            return k


_DISKS: list[_Capacity] = []
_DISKS_LOCK = threading.Lock()


@contextlib.contextmanager
def simulated_full_disk(directory: str | Path, capacity_bytes: int,
                        names: Collection[str] | None = None) -> Iterator[None]:
    """While active, the :class:`GuardedFile` s opened in this process under ``directory``
    (``names``: only the files so named, e.g. ``["telemetry.tlog"]``: the disk fills with
    them and the rest still fits) share ``capacity_bytes`` bytes: the write that would pass
    them writes what fits, then fails with ENOSPC (every later write too). A test helper (a
    fault to inject); files opened before it or elsewhere are not affected."""
    disk = _Capacity(Path(directory).resolve(), capacity_bytes,
                     None if names is None else frozenset(names))
    with _DISKS_LOCK:
        _DISKS.append(disk)
    try:
        yield
    finally:
        with _DISKS_LOCK:
            _DISKS.remove(disk)


def _capacity_for(path: Path) -> _Capacity | None:
    with _DISKS_LOCK:
        disks = list(_DISKS)
    resolved = path.resolve()
    for disk in disks:
        if disk.covers(resolved):
            return disk
    return None


class GuardedFile:
    """A binary file opened for writing (``append``: after what is there; else truncated)
    whose :meth:`write` never raises: see the module docstring. Opening it does not raise
    either (a file that cannot be opened is a failed one). Thread-safe."""

    def __init__(self, path: str | Path, *, append: bool = False,
                 watch: WriteWatch | None = None) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._watch = watch
        self._disk = _capacity_for(self.path)
        self._fd: int | None = None
        #: the error that stopped this file (None: every write so far is on disk)
        self.error: OSError | None = None
        self._reported = False
        self._good = 0  # the file's size after its last complete write
        flags = os.O_WRONLY | os.O_CREAT | (os.O_APPEND if append else os.O_TRUNC)
        try:
            self._fd = os.open(self.path, flags, 0o644)
            self._good = os.fstat(self._fd).st_size
        except OSError as exc:
            self._fail(exc)

    @property
    def failed(self) -> bool:
        return self.error is not None

    def watch(self, watch: WriteWatch) -> None:
        """Report to ``watch`` from now on (a failure already met, at once)."""
        with self._lock:
            self._watch = watch
            if self.error is not None and not self._reported:
                self._report()

    def write(self, data: bytes) -> bool:
        """Write ``data`` whole; False (nothing of it kept) when it could not be, or the file
        is closed."""
        with self._lock:
            if self.error is not None:
                if self._watch is not None:
                    self._watch.dropped()
                return False
            if self._fd is None:
                return False
            try:
                self._write_all(self._fd, memoryview(data))
            except OSError as exc:
                with contextlib.suppress(OSError):
                    os.ftruncate(self._fd, self._good)  # shrinking needs no free space
                self._fail(exc)
                return False
            self._good += len(data)
            return True

    def _write_all(self, fd: int, view: memoryview) -> None:
        n = len(view)
        if self._disk is not None:
            fits = self._disk.take(n)
            if fits < n:
                if fits:
                    os.write(fd, view[:fits])
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self.path))
        off = 0
        while off < n:
            off += os.write(fd, view[off:])

    def _fail(self, exc: OSError) -> None:
        self.error = exc
        if self._watch is not None:
            self._report()

    def _report(self) -> None:
        assert self._watch is not None and self.error is not None
        self._reported = True
        self._watch.failed(self.path.name, self.error)

    def close(self) -> None:
        """Close the file (idempotent; never raises)."""
        with self._lock:
            if self._fd is not None:
                with contextlib.suppress(OSError):
                    os.close(self._fd)
                self._fd = None

    @property
    def closed(self) -> bool:
        return self._fd is None


def write_atomic(path: str | Path, data: bytes, watch: WriteWatch | None = None) -> bool:
    """Write the whole file ``path`` through ``path.tmp`` and a rename; False (said to
    ``watch``; the old file, if any, untouched and the temporary one removed) on failure."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    f = GuardedFile(tmp, watch=None)
    ok = f.write(data)
    f.close()
    if ok:
        try:
            os.replace(tmp, path)
            return True
        except OSError as exc:
            f.error = exc
    with contextlib.suppress(OSError):
        tmp.unlink()
    if watch is not None and f.error is not None:
        watch.failed(path.name, f.error)
    return False
