"""The MAVLink mission protocol from the station's side, over a :class:`gcs.link.VehicleLink`:
download, upload and clear of the vehicle's MISSION, FENCE and RALLY lists, and its home.

- **Download**: MISSION_REQUEST_LIST -> MISSION_COUNT, then MISSION_REQUEST_INT for each item
  (answered by MISSION_ITEM_INT, or MISSION_ITEM from an old vehicle), then MISSION_ACK.
- **Upload**: MISSION_COUNT, then whatever the vehicle asks for (MISSION_REQUEST_INT or the
  legacy MISSION_REQUEST, which PX4 and ArduPilot both use) is answered with MISSION_ITEM_INT,
  until the vehicle's MISSION_ACK. When that final ACK is lost, the last item is sent again
  (PX4 acknowledges it again); if that does not settle it either, the list is downloaded and
  compared with what was sent.
- **Clear**: MISSION_CLEAR_ALL -> MISSION_ACK.

Every wait has a timeout (``timeout_s``: wall s on a wall-clock link, vehicle s in lockstep,
where each wait advances the vehicle's world) and ``retries`` re-sends; failures are typed:
:class:`MissionTimeout` (the vehicle went quiet), :class:`MissionRefused` (it answered with a
MAV_MISSION_RESULT other than ACCEPTED). Positions as on the wire: ``x``/``y`` degE7 in a
global frame, ``z`` m per the frame.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from gcs.link.tap_client import TapClient
from gcs.link.wire import mavlink
from mavcommon.mission import (
    MissionItem,
    MissionResult,
    MissionType,
    item_from_message,
)

if TYPE_CHECKING:
    from gcs.link.vehicle import VehicleLink

HOME_POSITION_ID = 242

#: MAV_MISSION_RESULT names (MISSION_ACK ``type``).
RESULT_NAMES = {r.value: r.name for r in MissionResult}


class MissionProtocolError(RuntimeError):
    """The mission protocol failed (one line: which list, what was missing or refused)."""


class MissionTimeout(MissionProtocolError):
    """The vehicle did not answer (after every retry)."""


class MissionRefused(MissionProtocolError):
    """The vehicle answered with an error ``result`` (MAV_MISSION_RESULT)."""

    def __init__(self, message: str, result: int) -> None:
        super().__init__(message)
        self.result = result

    @property
    def result_name(self) -> str:
        return RESULT_NAMES.get(self.result, str(self.result))


def same_item(sent: MissionItem, got: MissionItem) -> bool:
    """``got`` (downloaded) stores ``sent``: same command and place (within float32 of the
    vehicle's storage), same p1/p2. Frames and z may come back re-expressed (ArduPilot folds
    the ``_INT`` frames, keeps no fence altitude)."""
    def close(a: float, b: float) -> bool:
        return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-3 * max(1.0, abs(a))

    return (sent.command == got.command and abs(sent.x - got.x) <= 2 and abs(sent.y - got.y) <= 2
            and close(sent.params[0], got.params[0]) and close(sent.params[1], got.params[1]))


class MissionClient(TapClient):
    """The mission protocol with the vehicle behind ``link`` (connected: a HEARTBEAT heard).
    ``timeout_s`` is one wait; ``retries`` the re-sends after it. Use as a context manager
    (the message tap is removed on exit)."""

    def __init__(self, link: VehicleLink, timeout_s: float = 1.5, retries: int = 5) -> None:
        self.link = link
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        st = link.telemetry()
        self.sysid = int(st.vehicle_sysid)
        self.compid = int(st.vehicle_compid)
        self.own_sysid = int(link.conn.mav.srcSystem)
        #: ArduPilot numbers home as mission item 0 (and reads it back as home)
        self.ardupilot = st.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        self._pos = 0
        self._lock = threading.Lock()
        self._inbox: list[Any] = []
        self.home_msg: Any = None
        self._listen()

    # ------------------------------------------------------------------ receiving
    def _tap(self, msg: Any, _now: float) -> bool:
        kind = msg.get_type()
        if msg.get_srcSystem() != self.sysid:
            return False
        if kind == "HOME_POSITION":
            self.home_msg = msg
            return True
        if kind not in ("MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_REQUEST",
                        "MISSION_REQUEST_INT", "MISSION_ACK"):
            return False
        if int(getattr(msg, "target_system", 0)) not in (0, self.own_sysid):
            return False
        with self._lock:
            self._inbox.append(msg)
        return True

    def _mark(self) -> int:
        with self._lock:
            return len(self._inbox)

    def _wait(self, after: int, match: Callable[[Any], bool]) -> Any | None:
        """The first message since index ``after`` that ``match`` accepts (None after one
        ``timeout_s``); ``self._pos`` is then the index to look from next."""
        found: list[Any] = []

        def seen(_s: object) -> bool:
            with self._lock:
                for i in range(after, len(self._inbox)):
                    if match(self._inbox[i]):
                        found.append(self._inbox[i])
                        self._pos = i + 1
                        return True
            return False

        self.link.wait_for(seen, self.timeout_s)
        return found[0] if found else None

    def _send(self, build: Callable[[Any], None]) -> None:
        self.link.send_message(build)

    @staticmethod
    def _of(mtype: MissionType, kinds: tuple[str, ...]) -> Callable[[Any], bool]:
        def match(m: Any) -> bool:
            return m.get_type() in kinds and int(getattr(m, "mission_type", 0)) == mtype
        return match

    def _refused(self, what: str, ack: Any) -> MissionRefused:
        r = int(ack.type)
        return MissionRefused(f"{what}: the vehicle answered {RESULT_NAMES.get(r, r)}", r)

    # ------------------------------------------------------------------ download
    def download(self, mtype: MissionType) -> list[MissionItem]:
        """The vehicle's ``mtype`` list, in its own numbering (ArduPilot's item 0 is home)."""
        what = f"{mtype.name} download"
        count_msg = None
        for _ in range(self.retries + 1):
            mark = self._mark()
            self._send(lambda mav: mav.mission_request_list_send(self.sysid, self.compid,
                                                                 int(mtype)))
            got = self._wait(mark, self._of(mtype, ("MISSION_COUNT", "MISSION_ACK")))
            if got is not None and got.get_type() == "MISSION_ACK":
                raise self._refused(what, got)
            if got is not None:
                count_msg = got
                break
        if count_msg is None:
            raise MissionTimeout(f"{what}: no MISSION_COUNT after {self.retries + 1} "
                                 "MISSION_REQUEST_LIST(s)")
        items = [self._fetch(mtype, seq, what) for seq in range(int(count_msg.count))]
        self._send(lambda mav: mav.mission_ack_send(self.sysid, self.compid,
                                                    mavlink.MAV_MISSION_ACCEPTED, int(mtype)))
        return items

    def _fetch(self, mtype: MissionType, seq: int, what: str) -> MissionItem:
        def match(m: Any) -> bool:
            if int(getattr(m, "mission_type", 0)) != mtype:
                return False
            return m.get_type() == "MISSION_ACK" or (
                m.get_type() in ("MISSION_ITEM_INT", "MISSION_ITEM") and int(m.seq) == seq)

        for _ in range(self.retries + 1):
            mark = self._mark()
            self._send(lambda mav: mav.mission_request_int_send(self.sysid, self.compid, seq,
                                                                int(mtype)))
            got = self._wait(mark, match)
            if got is None:
                continue
            if got.get_type() == "MISSION_ACK":
                raise self._refused(f"{what} of item {seq}", got)
            return item_from_message(got)
        raise MissionTimeout(f"{what}: item {seq} never came ({self.retries + 1} requests)")

    # ------------------------------------------------------------------ upload
    def upload(self, mtype: MissionType, items: list[MissionItem]) -> None:
        """Replace the vehicle's ``mtype`` list with ``items`` (in the vehicle's numbering:
        on ArduPilot item 0 is home). MissionRefused / MissionTimeout on failure."""
        what = f"{mtype.name} upload of {len(items)} item(s)"
        match = self._of(mtype, ("MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"))
        pos = self._mark()
        self._send_count(mtype, len(items))
        requested = -1
        silent = 0
        last_resent = False
        while True:
            got = self._wait(pos, match)
            if got is None:
                silent += 1
                if silent > self.retries:
                    if requested == len(items) - 1 and len(items) > 0:
                        return self._verify(mtype, items, what)
                    raise MissionTimeout(f"{what}: the vehicle went quiet after item "
                                         f"{requested} ({self.retries + 1} waits)")
                if requested < 0:
                    self._send_count(mtype, len(items))  # the count (or its answer) was lost
                elif requested == len(items) - 1:
                    self._send_item(mtype, items, requested)  # the final ACK was lost
                    last_resent = True
                continue
            pos = self._pos
            silent = 0
            if got.get_type() == "MISSION_ACK":
                if int(got.type) == mavlink.MAV_MISSION_ACCEPTED and requested == len(items) - 1:
                    return None
                if last_resent:  # ArduPilot answers a repeated last item with ERROR
                    return self._verify(mtype, items, what)
                raise self._refused(what, got)
            seq = int(got.seq)
            if not 0 <= seq < len(items):
                raise MissionProtocolError(f"{what}: the vehicle asked for item {seq}")
            requested = max(requested, seq)
            self._send_item(mtype, items, seq)

    def _send_count(self, mtype: MissionType, n: int) -> None:
        self._send(lambda mav: mav.mission_count_send(self.sysid, self.compid, n, int(mtype)))

    def _send_item(self, mtype: MissionType, items: list[MissionItem], seq: int) -> None:
        it = items[seq]
        self._send(lambda mav: mav.mission_item_int_send(
            self.sysid, self.compid, seq, it.frame, it.command, int(seq == 0), it.autocontinue,
            *it.params, it.x, it.y, it.z, int(mtype)))

    def _verify(self, mtype: MissionType, items: list[MissionItem], what: str) -> None:
        """No final ACK: download the list and compare it with what was sent (ArduPilot's
        mission item 0 reads back as home, whatever was sent)."""
        back = self.download(mtype)
        skip = 1 if self.ardupilot and mtype is MissionType.MISSION else 0
        if len(back) != len(items) or not all(
                same_item(a, b) for a, b in zip(items[skip:], back[skip:], strict=True)):
            raise MissionTimeout(f"{what}: no final MISSION_ACK, and the vehicle's list differs "
                                 "from what was sent")

    # ------------------------------------------------------------------ clear, home
    def clear(self, mtype: MissionType) -> None:
        """MISSION_CLEAR_ALL of ``mtype`` (ALL: the three lists)."""
        what = f"{mtype.name} clear"
        for _ in range(self.retries + 1):
            mark = self._mark()
            self._send(lambda mav: mav.mission_clear_all_send(self.sysid, self.compid,
                                                              int(mtype)))
            got = self._wait(mark, self._of(mtype, ("MISSION_ACK",)))
            if got is None:
                continue
            if int(got.type) != mavlink.MAV_MISSION_ACCEPTED:
                raise self._refused(what, got)
            return
        raise MissionTimeout(f"{what}: no MISSION_ACK after {self.retries + 1} tries")

    def home(self) -> tuple[float, float, float]:
        """The vehicle's HOME_POSITION (lat deg, lon deg, alt m AMSL), asked for with
        MAV_CMD_REQUEST_MESSAGE (a streamed one is taken too)."""
        for _ in range(self.retries + 1):
            if self.home_msg is not None:
                break
            self.link.send_command_nowait(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                          (float(HOME_POSITION_ID),))
            self.link.wait_for(lambda _s: self.home_msg is not None, self.timeout_s)
        m = self.home_msg
        if m is None:
            raise MissionTimeout(f"no HOME_POSITION after {self.retries + 1} requests")
        return m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0
