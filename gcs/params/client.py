"""The MAVLink parameter protocol from the station's side, over a :class:`gcs.link.
VehicleLink`: the whole list (PARAM_REQUEST_LIST, then PARAM_REQUEST_READ by index for what a
lossy link dropped), one parameter by name, and a PARAM_SET read back.

Values are decoded with the vehicle's integer encoding (:func:`gcs.params.wire.encoding_for`
from its HEARTBEAT). Timeouts are wall seconds on a wall-clock link and vehicle seconds in
lockstep (where every wait advances the vehicle's world).
"""

from __future__ import annotations

import enum
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from gcs.link.tap_client import TapClient
from gcs.params.qgc import Param, ParamSet
from gcs.params.wire import Encoding, ParamType, decode, encode, encoding_for, same_value

if TYPE_CHECKING:
    from gcs.link import VehicleLink

#: PARAM_REQUEST_READs in flight at once while filling the holes of a list.
READ_BATCH = 10


class ParamProtocolError(RuntimeError):
    """The vehicle did not answer the parameter protocol (message says what is missing)."""


class WriteStatus(enum.Enum):
    """The outcome of one verified PARAM_SET."""

    VERIFIED = "verified"  # read back equal to the value written
    REJECTED = "rejected"  # the vehicle answered, with a different value (kept its old one)
    NO_ANSWER = "no answer"  # no PARAM_VALUE (PX4: a type mismatch; an unknown name)


@dataclass(frozen=True)
class WriteResult:
    """What :meth:`ParamClient.write` found: the status and the value read back (None when
    the vehicle did not answer)."""

    status: WriteStatus
    read_back: float | int | None


@dataclass(frozen=True)
class _Received:
    name: str
    wire_value: float
    ptype: int
    count: int
    index: int
    wall: float


def _text(raw: Any) -> str:
    s = raw if isinstance(raw, str) else bytes(raw).decode("ascii", "replace")
    return s.split("\x00", 1)[0]


class ParamClient(TapClient):
    """Parameter exchange with the vehicle behind ``link`` (connected: a HEARTBEAT heard).
    ``timeout_s`` is one wait for an answer; ``retries`` re-sends after it."""

    def __init__(self, link: VehicleLink, timeout_s: float = 1.0, retries: int = 3) -> None:
        self.link = link
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        st = link.telemetry()
        self.sysid = int(st.vehicle_sysid)
        self.compid = int(st.vehicle_compid)
        self.encoding: Encoding = encoding_for(st.autopilot)
        self._lock = threading.Lock()
        self._by_index: dict[int, _Received] = {}
        self._by_name: dict[str, _Received] = {}
        self._count: int | None = None
        self._seq = 0
        self._listen()

    def _tap(self, msg: Any, now: float) -> bool:
        if msg.get_type() != "PARAM_VALUE" or msg.get_srcSystem() != self.sysid:
            return False
        rec = _Received(_text(msg.param_id), float(msg.param_value), int(msg.param_type),
                        int(msg.param_count), int(msg.param_index), now)
        with self._lock:
            self._seq += 1
            self._by_name[rec.name] = rec
            if 0 <= rec.index < 0xFFFF and rec.name != "_HASH_CHECK":
                self._by_index[rec.index] = rec
                self._count = rec.count
        return True

    def _param(self, rec: _Received) -> Param:
        try:
            ptype = ParamType(rec.ptype)
        except ValueError:
            ptype = ParamType.REAL32
        return Param(rec.name, decode(rec.wire_value, ptype, self.encoding), ptype)

    def _wait(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        return self.link.wait_for(lambda _s: pred(), timeout_s) is not None

    # ------------------------------------------------------------------ list
    def fetch_all(self, progress: Callable[[int, int], None] | None = None) -> ParamSet:
        """Every parameter: PARAM_REQUEST_LIST, collected until the stream stops, then the
        missing indices read one by one. ``progress(received, count)`` after each wait.
        ParamProtocolError if no PARAM_VALUE comes or indices stay missing after retries."""
        for _attempt in range(self.retries + 1):
            self.link.send_message(
                lambda mav: mav.param_request_list_send(self.sysid, self.compid))
            if self._wait(lambda: self._count is not None, self.timeout_s):
                break
        else:
            raise ParamProtocolError(f"no PARAM_VALUE after {self.retries + 1} "
                                     "PARAM_REQUEST_LIST(s)")
        last = -1
        while True:  # the list streams: wait while new values keep arriving
            with self._lock:
                seq = self._seq
            if progress is not None:
                progress(len(self._by_index), self._count or 0)
            if len(self._by_index) >= (self._count or 0) or seq == last:
                break
            last = seq
            self._wait(lambda s=seq: self._seq != s, self.timeout_s / 2)
        self._fill_holes(progress)
        assert self._count is not None
        ps = ParamSet(sysid=self.sysid)
        for i in range(self._count):
            p = self._param(self._by_index[i])
            ps.params[p.name] = p
        return ps

    def _missing(self) -> list[int]:
        with self._lock:
            return [i for i in range(self._count or 0) if i not in self._by_index]

    def _fill_holes(self, progress: Callable[[int, int], None] | None) -> None:
        for _attempt in range(self.retries + 1):
            missing = self._missing()
            if not missing:
                return
            for k in range(0, len(missing), READ_BATCH):
                batch = missing[k:k + READ_BATCH]
                for idx in batch:
                    self.link.send_message(lambda mav, i=idx: mav.param_request_read_send(
                        self.sysid, self.compid, b"", i))
                self._wait(lambda b=batch: all(i in self._by_index for i in b), self.timeout_s)
                if progress is not None:
                    progress(len(self._by_index), self._count or 0)
        missing = self._missing()
        if missing:
            raise ParamProtocolError(
                f"{len(missing)} of {self._count} parameters never arrived (indices "
                f"{missing[:8]}{' ...' if len(missing) > 8 else ''})")

    # ------------------------------------------------------------------ one parameter
    def _exchange(self, name: str, send: Callable[[Any], None]) -> _Received | None:
        for _attempt in range(self.retries + 1):
            t_send = time.monotonic()
            self.link.send_message(send)

            def fresh(t: float = t_send) -> bool:
                rec = self._by_name.get(name)
                return rec is not None and rec.wall >= t

            if self._wait(fresh, self.timeout_s):
                return self._by_name[name]
        return None

    def read(self, name: str) -> Param | None:
        """One parameter by name (PARAM_REQUEST_READ); None if the vehicle never answers
        (an unknown name)."""
        rec = self._exchange(name, lambda mav: mav.param_request_read_send(
            self.sysid, self.compid, name.encode("ascii"), -1))
        return None if rec is None else self._param(rec)

    def write(self, name: str, value: float | int, ptype: ParamType) -> WriteResult:
        """PARAM_SET ``name`` = ``value`` as ``ptype`` (encoded for this vehicle), then read
        it back by name. ValueError (nothing sent) if ``value`` does not fit ``ptype``."""
        wire_value = encode(value, ptype, self.encoding)
        rec = self._exchange(name, lambda mav: mav.param_set_send(
            self.sysid, self.compid, name.encode("ascii"), wire_value, int(ptype)))
        if rec is None:
            return WriteResult(WriteStatus.NO_ANSWER, None)
        back = self.read(name)
        if back is None:
            return WriteResult(WriteStatus.NO_ANSWER, None)
        ok = same_value(back.value, value, ptype)
        return WriteResult(WriteStatus.VERIFIED if ok else WriteStatus.REJECTED, back.value)
