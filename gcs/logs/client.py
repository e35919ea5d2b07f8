"""The MAVLink log protocol from the station's side (LOG_REQUEST_LIST -> LOG_ENTRY,
LOG_REQUEST_DATA -> LOG_DATA, LOG_REQUEST_END), over a :class:`gcs.link.VehicleLink`.

A download asks for windows of :data:`WINDOW_CHUNKS` LOG_DATA (90 bytes each), collects what
arrives, asks again for the holes a lossy link left, and appends each completed window to
``NAME.partial`` (with ``NAME.partial.json`` naming the log: id, size, UTC time). Only a log
received to its last byte is renamed to ``NAME``; a download cut short (a dead link, too
many losses) leaves the ``.partial`` pair, and the next download of the same log resumes
after its last whole window. Timeouts are wall s (vehicle s in lockstep).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gcs.link.tap_client import TapClient

if TYPE_CHECKING:
    from gcs.link import VehicleLink

#: LOG_DATA payload (bytes)
CHUNK = 90
#: LOG_DATA asked for per LOG_REQUEST_DATA
WINDOW_CHUNKS = 64
#: a request with no new LOG_DATA for this many rounds in a row fails the download
MAX_STALLS = 8
PARTIAL = ".partial"
#: a burst is over when no LOG_DATA came for this long after its last one (wall s)
QUIET_S = 0.04


#: LOG_REQUEST_LIST sent at most this many times before the list is given up
LIST_ATTEMPTS = 10

class LogProtocolError(RuntimeError):
    """The vehicle did not answer the log protocol (one line)."""


class LogDownloadError(RuntimeError):
    """A download stopped before the end; ``partial`` is the file kept (resumable)."""

    def __init__(self, message: str, partial: Path) -> None:
        super().__init__(message)
        self.partial = partial


@dataclass(frozen=True)
class LogInfo:
    """One LOG_ENTRY: id, UTC start (s, 0 if unknown), size (bytes)."""

    log_id: int
    time_utc: int
    size: int


@dataclass(frozen=True)
class Download:
    """A finished download: the file, its size, the bytes fetched now (the rest was resumed),
    LOG_REQUEST_DATA sent and the holes asked for again."""

    path: Path
    size: int
    fetched: int
    requests: int
    rerequests: int


class LogClient(TapClient):
    """Log protocol exchange with the vehicle behind ``link`` (a HEARTBEAT heard)."""

    def __init__(self, link: VehicleLink, timeout_s: float = 1.0, retries: int = 3) -> None:
        self.link = link
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        st = link.telemetry()
        self.sysid, self.compid = int(st.vehicle_sysid), int(st.vehicle_compid)
        self._lock = threading.Lock()
        self._entries: dict[int, LogInfo] = {}
        self._num_logs: int | None = None
        self._chunks: dict[int, bytes] = {}
        self._eof: int | None = None
        self._want_id = -1
        self._seq = 0
        self._last_rx = 0.0
        self._listen()

    def _tap(self, msg: Any, _now: float) -> bool:
        mtype = msg.get_type()
        if mtype not in ("LOG_ENTRY", "LOG_DATA") or msg.get_srcSystem() != self.sysid:
            return False
        with self._lock:
            self._seq += 1
            if mtype == "LOG_ENTRY":
                self._num_logs = int(msg.num_logs)
                if int(msg.num_logs) > 0:
                    self._entries[int(msg.id)] = LogInfo(int(msg.id), int(msg.time_utc),
                                                         int(msg.size))
            elif int(msg.id) == self._want_id:
                self._last_rx = time.monotonic()
                n = int(msg.count)
                if n == 0:
                    self._eof = int(msg.ofs)
                else:
                    self._chunks[int(msg.ofs)] = bytes(msg.data[:n])
        return True

    def _wait(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        return self.link.wait_for(lambda _s: pred(), timeout_s) is not None

    def _send(self, build: Callable[[Any], None]) -> None:
        self.link.send_message(build)

    # ------------------------------------------------------------------ list
    def list_logs(self) -> list[LogInfo]:
        """The vehicle's logs, oldest first (empty: it has none). LogProtocolError if no
        LOG_ENTRY answers after :data:`LIST_ATTEMPTS` requests (at least the retries + 1): the
        request is cheap, and on a lossy link (20 % each way) four tries all fail 1.7 % of the
        time, ten 0.004 %."""
        attempts = max(self.retries + 1, LIST_ATTEMPTS)
        for _attempt in range(attempts):
            self._send(lambda mav: mav.log_request_list_send(self.sysid, self.compid, 0, 0xFFFF))
            if not self._wait(lambda: self._num_logs is not None, self.timeout_s):
                continue
            n = self._num_logs or 0
            self._wait(lambda k=n: len(self._entries) >= k, self.timeout_s)
            if len(self._entries) >= n:
                return [self._entries[k] for k in sorted(self._entries)]
        if self._num_logs is None:
            raise LogProtocolError(f"no LOG_ENTRY after {attempts} LOG_REQUEST_LIST(s)"
                                   " (does the vehicle serve its logs over MAVLink?)")
        raise LogProtocolError(f"{len(self._entries)} of {self._num_logs} LOG_ENTRY received")

    # ------------------------------------------------------------------ download
    def _runs(self, offsets: list[int], end: int) -> list[tuple[int, int]]:
        """The missing (offset, count) runs among ``offsets`` (a window ending at ``end``)."""
        with self._lock:
            missing = [o for o in offsets if o not in self._chunks]
        runs: list[tuple[int, int]] = []
        for o in missing:
            if runs and runs[-1][0] + runs[-1][1] == o:
                runs[-1] = (runs[-1][0], runs[-1][1] + CHUNK)
            else:
                runs.append((o, CHUNK))
        return [(o, min(c, end - o)) for o, c in runs]

    def _window(self, log: LogInfo, start: int, end: int) -> tuple[bytes, int, int]:
        """Bytes [start, end) of ``log`` (fewer if the link failed), requests, re-requests:
        each round asks for every missing run at once, then waits for them all or for the
        burst to end (:data:`QUIET_S` without LOG_DATA)."""
        requests = rerequests = stalls = 0
        offsets = list(range(start, end, CHUNK))
        while stalls < MAX_STALLS:
            runs = self._runs(offsets, end)
            if not runs:
                break
            before, t_send = self._seq, time.monotonic()
            for o, c in runs:
                self._send(lambda mav, o=o, c=c: mav.log_request_data_send(
                    self.sysid, self.compid, log.log_id, o, c))
            requests += len(runs)
            rerequests += sum(o != start for o, _ in runs)

            def done(o: list[int] = offsets, t0: float = t_send) -> bool:
                if all(x in self._chunks for x in o):
                    return True
                return self._last_rx > t0 and time.monotonic() - self._last_rx > QUIET_S

            self._wait(done, self.timeout_s)
            stalls = stalls + 1 if self._seq == before else 0
        data = bytearray()
        for o in offsets:
            c = self._chunks.get(o)
            if c is None:
                break
            data += c
        return bytes(data[: end - start]), requests, rerequests

    def download(self, log: LogInfo, path: Path,
                 progress: Callable[[int, int], None] | None = None) -> Download:
        """Fetch ``log`` into ``path`` (resuming ``path.partial``); LogDownloadError keeps the
        partial file when the vehicle stops answering."""
        path = Path(path)
        partial = path.with_name(path.name + PARTIAL)
        meta = path.with_name(path.name + PARTIAL + ".json")
        about = {"log_id": log.log_id, "size": log.size, "time_utc": log.time_utc}
        have = 0
        if partial.exists() and meta.exists():
            try:
                same = json.loads(meta.read_text()) == about
            except (OSError, ValueError):
                same = False
            have = partial.stat().st_size if same else 0
            have -= have % CHUNK if have < log.size else 0
        path.parent.mkdir(parents=True, exist_ok=True)
        meta.write_text(json.dumps(about))
        with open(partial, "r+b" if have else "wb") as f:
            f.truncate(have)
            f.seek(have)
            return self._fetch(log, path, partial, meta, f, have, progress)

    def _fetch(self, log: LogInfo, path: Path, partial: Path, meta: Path, f: Any, have: int,
               progress: Callable[[int, int], None] | None) -> Download:
        resumed, requests, rerequests = have, 0, 0
        with self._lock:
            self._want_id, self._chunks, self._eof = log.log_id, {}, None
        try:
            while have < log.size:
                end = min(log.size, have + WINDOW_CHUNKS * CHUNK)
                data, n_req, n_re = self._window(log, have, end)
                requests, rerequests = requests + n_req, rerequests + n_re
                f.write(data)
                f.flush()
                have += len(data)
                with self._lock:
                    self._chunks = {o: c for o, c in self._chunks.items() if o >= have}
                if progress is not None:
                    progress(have, log.size)
                if have < end:
                    raise LogDownloadError(
                        f"log {log.log_id}: no LOG_DATA for {MAX_STALLS} requests in a row at "
                        f"byte {have} of {log.size}; kept {partial} (run again to resume)",
                        partial)
        finally:
            self._want_id = -1
            self._send(lambda mav: mav.log_request_end_send(self.sysid, self.compid))
        f.close()
        partial.replace(path)
        meta.unlink(missing_ok=True)
        return Download(path, log.size, log.size - resumed, requests, rerequests)
