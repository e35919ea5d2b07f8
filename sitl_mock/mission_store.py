"""The mock's mission store: the MAVLink mission protocol for MISSION, FENCE and RALLY.

Upload (GCS MISSION_COUNT -> vehicle MISSION_REQUEST(_INT) per item -> GCS MISSION_ITEM(_INT)
-> vehicle MISSION_ACK), download (MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST(_INT)
-> MISSION_ITEM(_INT) ... -> GCS MISSION_ACK), MISSION_CLEAR_ALL, MISSION_SET_CURRENT and a
1 Hz MISSION_CURRENT, as the dialect's autopilot does them (:mod:`sitl_mock.mission_rules`):

- **PX4**: one transfer at a time, whatever the type. The vehicle asks with MISSION_REQUEST
  until the GCS has used an ``_INT`` message, then MISSION_REQUEST_INT (PX4's sticky int
  mode); an item of another sequence number is ignored, a repeated last item after the end is
  acknowledged again; an upload lands in a second slot, so a failed one leaves the stored list
  as it was; re-requests every 0.25 s, the transfer is dropped after 5 s of silence
  ("Operation timeout", no ACK); a busy vehicle answers MISSION_COUNT with ERROR and ignores
  downloads and clears (a STATUSTEXT says so). Global items come back in the ``_INT`` frames
  (5, 6) in int mode.
- **ArduPilot**: item 0 of the mission is home (always readable, read back as home); every
  upload asks with MISSION_REQUEST; MISSION_COUNT truncates the stored mission (and the rally
  list) at once and items are written as they arrive, the fence alone is kept apart until its
  upload completes (and is then checked); a wrong sequence number gets INVALID_SEQUENCE,
  another GCS's upload or a download during an upload DENIED; re-requests every 1 s, the
  upload is cancelled after 8 s (OPERATION_CANCELLED). Items come back in the non-``_INT``
  frames (0, 3), fence points with z = 0.

Times are simulated seconds (:meth:`MissionStore.tick` is called with the vehicle's clock).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from mavcommon.mission import (
    FRAME_GLOBAL,
    FRAME_GLOBAL_INT,
    FRAME_GLOBAL_REL,
    FRAME_GLOBAL_REL_INT,
    FRAME_MISSION,
    FRAME_TERRAIN,
    FRAME_TERRAIN_INT,
    RELATIVE_FRAMES,
    MissionItem,
    MissionType,
    item_from_message,
)
from mavcommon.mission import MissionResult as Result

from .mission_rules import NAV_WAYPOINT, MissionRules, check_item, fence_consistent

SEV_CRITICAL, SEV_WARNING, SEV_INFO = 2, 4, 6
#: MISSION_CURRENT period (simulated s)
CURRENT_PERIOD_S = 1.0
STORED_TYPES = (MissionType.MISSION, MissionType.FENCE, MissionType.RALLY)
_TYPE_WORD = {MissionType.MISSION: "Mission", MissionType.FENCE: "Fence",
              MissionType.RALLY: "Rally"}


@dataclass
class _Transfer:
    """One transfer in progress: its type, partner (link, sysid, compid), the next sequence
    number, the count, the staged items (uploads) and its timers (simulated s)."""

    mtype: MissionType
    link: Any
    sysid: int
    compid: int
    count: int
    upload: bool
    next_seq: int = 0
    staged: list[MissionItem] = field(default_factory=list)
    last_recv: float = 0.0
    last_sent: float = 0.0

    def partner(self, link: Any, m: Any) -> bool:
        return (m.get_srcSystem(), m.get_srcComponent()) == (self.sysid, self.compid)


def _mtype(m: Any) -> int:
    return int(getattr(m, "mission_type", 0))


class MissionStore:
    """The vehicle's mission, fence and rally lists and its side of the protocol.

    ``emit(link, msg)`` sends, ``say(severity, text)`` queues a STATUSTEXT, ``home()`` is
    (lat deg, lon deg, alt m AMSL), ``links()`` every link (MISSION_CURRENT goes to all).
    """

    def __init__(self, rules: MissionRules, emit: Callable[[Any, Any], None],
                 say: Callable[[int, str], None], home: Callable[[], tuple[float, float, float]],
                 links: Callable[[], list[Any]]) -> None:
        self.rules = rules
        self._emit = emit
        self._say = say
        self._home = home
        self._links = links
        self.items: dict[MissionType, list[MissionItem]] = {t: [] for t in STORED_TYPES}
        self.current_seq = 0
        #: transfers in progress: PX4 at most one (of any type), ArduPilot one upload per type
        self.transfers: dict[MissionType, _Transfer] = {}
        #: PX4's int mode: MISSION_REQUEST_INT once the GCS has used an _INT message
        self.int_mode = False
        #: PX4: the last upload's partner and end (a repeated last item is acknowledged again)
        self._last_upload: _Transfer | None = None
        self._next_current = 0.0
        self.now = 0.0
        #: protocol events by name (the mock's summary)
        self.stats: dict[str, int] = {}

    # ------------------------------------------------------------------ helpers
    def _count(self, key: str) -> None:
        self.stats[key] = self.stats.get(key, 0) + 1

    def _ack(self, link: Any, sysid: int, compid: int, result: Result, mtype: int) -> None:
        self._count(f"ack_{result.name.lower()}")
        self._emit(link, link.mav.mission_ack_encode(sysid, compid, int(result), int(mtype)))

    def _ack_to(self, link: Any, m: Any, result: Result, mtype: int | None = None) -> None:
        self._ack(link, m.get_srcSystem(), m.get_srcComponent(), result,
                  _mtype(m) if mtype is None else mtype)

    def _request(self, tr: _Transfer) -> None:
        mav = tr.link.mav
        use_int = self.rules.px4 and self.int_mode
        enc = mav.mission_request_int_encode if use_int else mav.mission_request_encode
        self._emit(tr.link, enc(tr.sysid, tr.compid, tr.next_seq, int(tr.mtype)))
        tr.last_sent = self.now

    def _busy(self) -> _Transfer | None:
        """PX4: the one transfer in progress (None: idle)."""
        return next(iter(self.transfers.values()), None)

    def count_of(self, mtype: MissionType) -> int:
        """Items the vehicle reports for ``mtype`` (MISSION_COUNT of a download)."""
        return len(self.items[mtype])

    # ------------------------------------------------------------------ dispatch
    def handle(self, link: Any, m: Any) -> bool:
        """Act on one mission-protocol message (False: not one). Call with ``now``, the
        vehicle's clock, set by :meth:`tick` or the caller."""
        handler = {
            "MISSION_COUNT": self._on_count, "MISSION_ITEM": self._on_item,
            "MISSION_ITEM_INT": self._on_item, "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST": self._on_request, "MISSION_REQUEST_INT": self._on_request,
            "MISSION_ACK": self._on_ack, "MISSION_CLEAR_ALL": self._on_clear,
            "MISSION_SET_CURRENT": self._on_set_current,
        }.get(m.get_type())
        if handler is None:
            return False
        if m.get_type().endswith("_INT"):
            self.int_mode = True
        elif m.get_type() in ("MISSION_ITEM", "MISSION_REQUEST"):
            self.int_mode = False
        handler(link, m)
        return True

    def _known(self, m: Any) -> MissionType | None:
        """The message's stored type (None: another; ArduPilot answers it with UNSUPPORTED,
        PX4, whose tables have no such slot, with NO_SPACE for an upload and an empty list
        otherwise)."""
        try:
            t = MissionType(_mtype(m))
        except ValueError:
            t = None
        if t in STORED_TYPES:
            return t
        return None

    # ------------------------------------------------------------------ upload
    def _on_count(self, link: Any, m: Any) -> None:
        mtype, count = self._known(m), int(m.count)
        if mtype is None:  # PX4 has no room for it (an empty one is "cleared")
            if self.rules.px4:
                self._ack_to(link, m, Result.NO_SPACE if count > 0 else Result.ACCEPTED)
            else:
                self._ack_to(link, m, Result.UNSUPPORTED)
            return
        if self.rules.px4 and not self._px4_count_allowed(link, m):
            return
        if not self.rules.px4:
            tr = self.transfers.get(mtype)
            if tr is not None:
                if not tr.partner(link, m):
                    self._ack_to(link, m, Result.DENIED)
                    return
                del self.transfers[mtype]  # the same GCS starts again
        if count > self.rules.max_items[mtype]:
            self._ack_to(link, m, Result.NO_SPACE)
            if not self.rules.px4:
                self._say(SEV_WARNING, f"Only {self.rules.max_items[mtype]} items are supported")
            return
        if not self.rules.staged(mtype):
            del self.items[mtype][count:]  # ArduPilot truncates the stored list now
        if count == 0:
            self.items[mtype] = []
            self._after_store(mtype)
            self._ack_to(link, m, Result.ACCEPTED)
            return
        tr = _Transfer(mtype, link, m.get_srcSystem(), m.get_srcComponent(), count, upload=True,
                       last_recv=self.now)
        self.transfers[mtype] = tr
        self._count("uploads_started")
        self._request(tr)

    def _px4_count_allowed(self, link: Any, m: Any) -> bool:
        """PX4's MISSION_COUNT while busy: a repeated count before the first item re-asks for
        it; anything else gets ERROR (and the transfer goes on)."""
        tr = self._busy()
        if tr is None:
            return True
        if tr.upload and tr.partner(link, m):
            tr.last_recv = self.now
            if tr.next_seq == 0:
                self._request(tr)  # our MISSION_REQUEST was lost
                return False
            self._say(SEV_CRITICAL, "WPM: REJ. CMD: Busy")
        else:
            self._say(SEV_CRITICAL, "WPM: IGN MISSION_COUNT: Busy")
        self._ack_to(link, m, Result.ERROR)
        return False

    def _on_item(self, link: Any, m: Any) -> None:
        mtype = self._known(m)
        if self.rules.px4:
            self._px4_item(link, m, mtype)
        else:
            self._ap_item(link, m, mtype)

    def _px4_item(self, link: Any, m: Any, mtype: MissionType | None) -> None:
        tr = self._busy()
        if tr is None:
            last = self._last_upload
            if last is None or not last.partner(link, m):
                self._say(SEV_CRITICAL, "REJ. MIS ITEM: partner id mismatch")
                return
            if int(m.seq) + 1 == last.count and _mtype(m) == last.mtype:
                self._ack_to(link, m, Result.ACCEPTED)  # our last ACK was lost
            else:
                self._say(SEV_CRITICAL, "IGN MISSION_ITEM: No transfer")
                self._ack_to(link, m, Result.ERROR)
            return
        if not tr.partner(link, m):
            self._say(SEV_CRITICAL, "REJ. MIS ITEM: partner id mismatch")
            return
        if mtype is not tr.mtype:
            self._ack_to(link, m, Result.ERROR)
            return
        if not tr.upload:
            self._say(SEV_CRITICAL, "IGN MISSION_ITEM: Busy")
            self._ack_to(link, m, Result.ERROR)
            return
        tr.last_recv = self.now
        if int(m.seq) != tr.next_seq:
            self._count("item_out_of_sequence")
            return  # PX4 ignores it; its re-request follows
        self._take_item(tr, m)

    def _ap_item(self, link: Any, m: Any, mtype: MissionType | None) -> None:
        if mtype is None:
            self._ack_to(link, m, Result.UNSUPPORTED)
            return
        tr = self.transfers.get(mtype)
        if tr is None:
            self._ack_to(link, m, Result.ERROR)
            return
        if int(m.seq) != tr.next_seq:
            self._ack_to(link, m, Result.INVALID_SEQUENCE)
            return
        if not tr.partner(link, m):
            self._ack_to(link, m, Result.DENIED)
            return
        self._take_item(tr, m)

    def _take_item(self, tr: _Transfer, m: Any) -> None:
        """Check and keep the item of sequence ``tr.next_seq``; ask for the next one or
        finish."""
        item = item_from_message(m)
        if m.get_type() == "MISSION_ITEM":
            self._count("float_items")
        result = check_item(self.rules, tr.mtype, item, m.get_type() == "MISSION_ITEM_INT")
        if result is not Result.ACCEPTED:
            self._abort(tr, result)
            if self.rules.px4:
                self._say(SEV_CRITICAL, "IGN MISSION_ITEM: Invalid item")
            return
        if self.rules.staged(tr.mtype):
            tr.staged.append(item)
        else:
            stored = self.items[tr.mtype]
            if tr.next_seq < len(stored):
                stored[tr.next_seq] = item
            else:
                stored.append(item)
        tr.next_seq += 1
        tr.last_recv = self.now
        if tr.next_seq < tr.count:
            self._request(tr)
            return
        self._finish(tr)

    def _finish(self, tr: _Transfer) -> None:
        del self.transfers[tr.mtype]
        if self.rules.staged(tr.mtype):
            if not self.rules.px4 and not fence_consistent(tr.staged):
                self._ack(tr.link, tr.sysid, tr.compid, Result.ERROR, tr.mtype)
                return
            self.items[tr.mtype] = list(tr.staged)
        self._last_upload = tr
        self._after_store(tr.mtype)
        self._count("uploads_completed")
        if not self.rules.px4 and tr.mtype is MissionType.MISSION:
            self._say(SEV_INFO, "Flight plan received")
        self._ack(tr.link, tr.sysid, tr.compid, Result.ACCEPTED, tr.mtype)

    def _abort(self, tr: _Transfer, result: Result) -> None:
        self.transfers.pop(tr.mtype, None)
        self._count("uploads_refused")
        self._ack(tr.link, tr.sysid, tr.compid, result, tr.mtype)

    def _after_store(self, mtype: MissionType) -> None:
        if mtype is MissionType.MISSION:
            self.current_seq = 0

    # ------------------------------------------------------------------ download
    def _on_request_list(self, link: Any, m: Any) -> None:
        mtype = self._known(m)
        if self.rules.px4:
            tr = self._busy()
            if tr is not None and not tr.upload and tr.next_seq >= tr.count:
                del self.transfers[tr.mtype]  # the last download ended without its ACK
                tr = None
            if tr is not None and (tr.upload or not tr.partner(link, m) or tr.mtype != mtype):
                self._say(SEV_INFO, "Mission download request ignored, already active")
                return
            count = 0 if mtype is None else self.count_of(mtype)
            if mtype is not None:
                self.transfers = {mtype: _Transfer(mtype, link, m.get_srcSystem(),
                                                   m.get_srcComponent(), count, upload=False,
                                                   last_recv=self.now)}
            self._emit(link, link.mav.mission_count_encode(
                m.get_srcSystem(), m.get_srcComponent(), count, _mtype(m)))
            return
        if mtype is None:
            self._ack_to(link, m, Result.UNSUPPORTED)
            return
        if mtype in self.transfers:
            self._ack_to(link, m, Result.DENIED)
            return
        self._emit(link, link.mav.mission_count_encode(
            m.get_srcSystem(), m.get_srcComponent(), self.count_of(mtype), int(mtype)))

    def _on_request(self, link: Any, m: Any) -> None:
        mtype, seq = self._known(m), int(m.seq)
        if self.rules.px4:
            self._px4_request(link, m, mtype, seq)
            return
        if mtype is None:
            self._ack_to(link, m, Result.UNSUPPORTED)
            return
        if mtype in self.transfers:
            self._ack_to(link, m, Result.DENIED)
            return
        home_ok = mtype is MissionType.MISSION and seq == 0
        if seq >= self.count_of(mtype) and not home_ok:
            self._emit(link, link.mav.mission_count_encode(
                m.get_srcSystem(), m.get_srcComponent(), self.count_of(mtype), int(mtype)))
            self._ack_to(link, m, Result.INVALID_SEQUENCE)
            return
        self._send_item(link, m, mtype, seq)

    def _px4_request(self, link: Any, m: Any, mtype: MissionType | None, seq: int) -> None:
        tr = self._busy()
        if tr is None:
            return  # PX4 silently ignores a request with no transfer
        if not tr.partner(link, m):
            self._say(SEV_CRITICAL, "WPM: REJ. CMD: partner id mismatch")
            return
        if tr.upload:
            self._say(SEV_CRITICAL, "WPM: REJ. CMD: Busy")
            return
        if mtype is not tr.mtype:
            return  # "Unexpected mission type": ignored
        tr.last_recv = self.now
        if seq == tr.next_seq and seq < tr.count:
            tr.next_seq += 1
        elif seq != tr.next_seq - 1:
            del self.transfers[tr.mtype]
            self._ack_to(link, m, Result.ERROR)
            self._say(SEV_CRITICAL, "WPM: REJ. CMD: Req. WP was unexpected")
            return
        self._send_item(link, m, tr.mtype, seq)

    def _send_item(self, link: Any, m: Any, mtype: MissionType, seq: int) -> None:
        """The stored item ``seq`` in the request's form (MISSION_ITEM_INT for
        MISSION_REQUEST_INT, else MISSION_ITEM) and the dialect's frames."""
        item = self._read(mtype, seq)
        frame = self._out_frame(mtype, item.frame, m.get_type() == "MISSION_REQUEST_INT")
        current = int(mtype is MissionType.MISSION and seq == self.current_seq)
        z = 0.0 if (mtype is MissionType.FENCE and not self.rules.px4) else item.z
        args = (m.get_srcSystem(), m.get_srcComponent(), seq, frame, item.command, current,
                item.autocontinue, *item.params)
        if m.get_type() == "MISSION_REQUEST_INT":
            msg = link.mav.mission_item_int_encode(*args, item.x, item.y, z, int(mtype))
        else:
            scale = 1.0 if item.frame == FRAME_MISSION else 1e-7
            msg = link.mav.mission_item_encode(*args, item.x * scale, item.y * scale, z, int(mtype))
        self._emit(link, msg)

    def _read(self, mtype: MissionType, seq: int) -> MissionItem:
        if self.rules.home_is_item_zero and mtype is MissionType.MISSION and seq == 0:
            lat, lon, alt = self._home()
            return MissionItem(NAV_WAYPOINT, FRAME_GLOBAL, (0.0, 0.0, 0.0, 0.0),
                            int(round(lat * 1e7)), int(round(lon * 1e7)), float(alt))
        return self.items[mtype][seq]

    def _out_frame(self, mtype: MissionType, frame: int, int_reply: bool) -> int:
        if frame == FRAME_MISSION:
            return frame
        relative = frame in RELATIVE_FRAMES
        if self.rules.px4:
            if mtype is MissionType.FENCE:
                relative = False  # PX4 keeps no altitude reference for fence points
            if int_reply:
                return FRAME_GLOBAL_REL_INT if relative else FRAME_GLOBAL_INT
            return FRAME_GLOBAL_REL if relative else FRAME_GLOBAL
        if mtype is MissionType.FENCE:
            return FRAME_GLOBAL
        if frame in (FRAME_TERRAIN, FRAME_TERRAIN_INT):
            return FRAME_TERRAIN
        return FRAME_GLOBAL_REL if relative else FRAME_GLOBAL

    def _on_ack(self, link: Any, m: Any) -> None:
        if not self.rules.px4:
            return  # ArduPilot keeps no download state
        tr = self._busy()
        if tr is None or not tr.partner(link, m) or _mtype(m) != tr.mtype:
            return
        if not tr.upload:
            del self.transfers[tr.mtype]
            return
        if int(m.type) == Result.UNSUPPORTED:  # the GCS wants the other form
            self.int_mode = not self.int_mode
            self._request(tr)
        elif int(m.type) == Result.OPERATION_CANCELLED:
            del self.transfers[tr.mtype]

    # ------------------------------------------------------------------ clear, current
    def _on_clear(self, link: Any, m: Any) -> None:
        raw = _mtype(m)
        types = list(STORED_TYPES) if raw == MissionType.ALL else [self._known(m)]
        if None in types:
            self._ack_to(link, m, Result.ERROR if self.rules.px4 else Result.UNSUPPORTED)
            return
        if self.rules.px4:
            if self._busy() is not None:
                self._say(SEV_CRITICAL, "WPM: IGN CLEAR CMD: Busy")
                return
        else:
            for t in types:
                tr = self.transfers.get(t)
                if tr is not None and not tr.partner(link, m):
                    self._ack_to(link, m, Result.DENIED)
                    return
                self.transfers.pop(t, None)
        for t in types:
            assert t is not None
            self.items[t] = []
            self._after_store(t)
        self._ack_to(link, m, Result.ACCEPTED, raw)

    def _on_set_current(self, link: Any, m: Any) -> None:
        seq = int(m.seq)
        if self.rules.px4 and self._busy() is not None:
            self._say(SEV_CRITICAL, "WPM: IGN WP CURR CMD: Busy")
            return
        if seq >= self.count_of(MissionType.MISSION):
            self._say(SEV_CRITICAL, "WPM: WP CURR CMD: Not in list")
            return
        self.current_seq = seq
        self._next_current = self.now  # MISSION_CURRENT at the next tick

    def mission_current(self, link: Any) -> Any:
        """MISSION_CURRENT: the current item and the count (PX4: UINT16_MAX when empty)."""
        n = self.count_of(MissionType.MISSION)
        total = n if n > 0 or not self.rules.px4 else 0xFFFF
        return link.mav.mission_current_encode(self.current_seq, total)

    # ------------------------------------------------------------------ timers
    def tick(self, now: float) -> None:
        """Re-requests, transfer timeouts and the 1 Hz MISSION_CURRENT at simulated ``now``."""
        self.now = now
        for tr in list(self.transfers.values()):
            if self.rules.px4:
                self._px4_timers(tr)
            else:
                self._ap_timers(tr)
        if now >= self._next_current:
            self._next_current = now + CURRENT_PERIOD_S
            for link in self._links():
                self._emit(link, self.mission_current(link))

    def _px4_timers(self, tr: _Transfer) -> None:
        if tr.upload and self.now - tr.last_sent > self.rules.retry_s:
            self._count("re_requests")
            self._request(tr)
        elif self.now - tr.last_recv > self.rules.timeout_s:
            del self.transfers[tr.mtype]
            self._count("timeouts")
            self._say(SEV_CRITICAL, "Operation timeout")

    def _ap_timers(self, tr: _Transfer) -> None:
        if self.now - tr.last_recv > self.rules.timeout_s:
            del self.transfers[tr.mtype]
            self._count("timeouts")
            self._say(SEV_WARNING, f"{_TYPE_WORD[tr.mtype]} upload timeout")
            self._ack(tr.link, tr.sysid, tr.compid, Result.OPERATION_CANCELLED, tr.mtype)
        elif self.now - tr.last_sent > self.rules.retry_s:
            self._count("re_requests")
            self._request(tr)

    def summary(self) -> dict[str, Any]:
        """Counts of the stored lists and the protocol events (the mock's summary.json)."""
        return {"items": {t.name.lower(): len(v) for t, v in self.items.items()},
                "events": dict(sorted(self.stats.items()))}


__all__ = ["MissionStore", "MissionType", "Result", "MissionItem"]
