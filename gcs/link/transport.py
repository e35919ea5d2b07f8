"""The MAVLink transport of one vehicle link: the pymavlink connection (optionally signed), a
receive thread handing every parsed frame to a callback, a GCS heartbeat thread, one send
lock for every outgoing frame, and the two-direction .tlog tee
(:class:`mavcommon.tlog.TlogWriter`). Knows nothing of what the frames mean.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gcs.link.errors import LinkError
from gcs.link.wire import GCS_COMPONENT_ID, GCS_SYSTEM_ID, mavlink, mavutil
from mavcommon.tlog import TlogWriter

#: receive-thread poll when no frame is waiting (wall s)
_IDLE_POLL_S = 0.02


class _HeldFrames:
    """A pymavlink ``file`` that keeps the frames written to it until :meth:`flush`."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self._frames: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self._frames.append(bytes(buf))

    def flush(self) -> None:
        if self._frames:
            data, self._frames = b"".join(self._frames), []
            self.inner.write(data)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


class MavTransport:
    """Connection + threads. ``on_message(msg, now)`` runs on the receive thread for every
    parsed frame (``now``: monotonic s at reception; frames failing to parse arrive as
    BAD_DATA); ``on_idle(now)`` runs there whenever no frame is waiting. The heartbeat thread
    sends a GCS HEARTBEAT every ``heartbeat_period_wall_s``. A callback raising does not stop
    the thread."""

    def __init__(
        self,
        url: str,
        *,
        on_message: Callable[[Any, float], None],
        on_idle: Callable[[float], None],
        heartbeat_period_wall_s: float,
        signing_key: bytes | None = None,
        tlog_path: str | Path | None = None,
        source_system: int = GCS_SYSTEM_ID,
        source_component: int = GCS_COMPONENT_ID,
    ) -> None:
        self.url = url
        self._on_message = on_message
        self._on_idle = on_idle
        self._hb_period = heartbeat_period_wall_s
        self._signed = signing_key is not None
        self.send_lock = threading.RLock()
        self.stop_event = threading.Event()
        self._threads: list[threading.Thread] = []
        #: frames whose ``on_message`` raised (a bug, counted so tests and records see it)
        self.callback_errors = 0
        self.last_callback_error = ""
        try:
            self.conn = mavutil.mavlink_connection(
                url,
                source_system=source_system,
                source_component=source_component,
                dialect="common",
                autoreconnect=True,
                robust_parsing=True,
            )
        except Exception as exc:  # pymavlink raises many types for a bad device string
            raise LinkError(f"cannot open MAVLink connection {url!r}: {exc}") from exc
        self.tlog: TlogWriter | None = None
        #: frames go into the tlog (a lockstep link turns it on at its first grant)
        self.tlog_enabled = True
        #: when set, a received frame goes into the tlog only while this returns True (a
        #: lockstep link: while a grant awaits its reply, so the tlog holds exactly the
        #: frames the grants caused, never a wall-timed one such as a halt notice)
        self.tlog_gate: Callable[[Any], bool] | None = None
        #: frames received while the gate was closed (wall-timed: no grant caused them)
        self.ungated_frames = 0
        self._hb_stop = threading.Event()
        if tlog_path is not None:
            # incoming frames are written by the receive thread (mavutil's own logfile hook
            # is skipped by its UDP classes), outgoing ones by the send callback
            self.tlog = TlogWriter(tlog_path)
        self.conn.mav.set_send_callback(self._on_sent)
        if signing_key is not None:
            self.conn.setup_signing(bytes(signing_key), sign_outgoing=True)

    def start(self) -> None:
        """Start the receive and heartbeat threads (idempotent)."""
        if self._threads:
            return
        loops = ((self._recv_loop, "mav-recv"), (self._heartbeat_loop, "mav-heartbeat"))
        for target, name in loops:
            th = threading.Thread(target=target, name=name, daemon=True)
            th.start()
            self._threads.append(th)

    def close(self) -> None:
        """Stop the threads, close the socket and the tlog (idempotent)."""
        self.stop_event.set()
        for th in self._threads:
            th.join(timeout=2.0)
        self._threads.clear()
        with self.send_lock, contextlib.suppress(Exception):
            self.conn.close()
        if self.tlog is not None:
            self.tlog.close()

    def switch_tlog(self, tlog_path: str | Path | None) -> None:
        """Close the tlog and tee every frame into ``tlog_path`` from now on (None: no tlog).
        Swapped under the send lock, so no outgoing frame is split between the two files; an
        incoming frame that arrives during the swap goes into one of them or neither."""
        with self.send_lock:
            old, self.tlog = self.tlog, (TlogWriter(tlog_path) if tlog_path is not None else None)
        if old is not None:
            old.close()

    @property
    def receiving(self) -> bool:
        """The receive thread is running."""
        return bool(self._threads) and self._threads[0].is_alive()

    def set_target(self, system: int, component: int) -> None:
        """Address the vehicle (mavutil's default target for its helpers)."""
        self.conn.target_system, self.conn.target_component = system, component

    def send(self, fn: Callable[[Any], None]) -> bool:
        """Run ``fn(mav)`` under the send lock (one frame sequence for all threads); False when
        closed or the socket refuses."""
        with self.send_lock:
            if self.stop_event.is_set():
                return False
            try:
                fn(self.conn.mav)
                return True
            except OSError:
                return False

    def send_heartbeat(self) -> bool:
        """One GCS HEARTBEAT (type GCS, autopilot INVALID)."""
        return self.send(
            lambda mav: mav.heartbeat_send(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE
            )
        )

    # ------------------------------------------------------------------ threads
    def hold_frames(self) -> None:
        """From now on, frames wait for :meth:`release_frames` and then go out together, as
        one UDP datagram (lockstep: a period's setpoint travels with its grant, one wake-up of
        the vehicle instead of two). Call under :attr:`send_lock`, from the one sending thread."""
        if not isinstance(self.conn.mav.file, _HeldFrames):
            self.conn.mav.file = _HeldFrames(self.conn.mav.file)

    def release_frames(self) -> None:
        """Send the held frames as one datagram (under :attr:`send_lock`)."""
        held = self.conn.mav.file
        if isinstance(held, _HeldFrames):
            held.flush()

    def stop_heartbeats(self) -> None:
        """End the wall-clock HEARTBEAT thread's sending (lockstep sends them itself)."""
        with self.send_lock:
            self._hb_stop.set()

    def _on_sent(self, msg: Any) -> None:
        if self.tlog is not None and self.tlog_enabled:
            self.tlog.write_frame(msg.get_msgbuf())

    def _heartbeat_loop(self) -> None:
        while not self.stop_event.is_set():
            with self.send_lock:
                if self._hb_stop.is_set():
                    return
                self.send_heartbeat()
            self.stop_event.wait(self._hb_period)

    def _recv_loop(self) -> None:
        # Parsing shares state with sending only through MAVLink 2 signing (the signing
        # timestamp); without a key, receive without the send lock so a setpoint never waits
        # behind a burst of incoming frames being decoded.
        parse_lock: contextlib.AbstractContextManager[Any] = (
            self.send_lock if self._signed else contextlib.nullcontext()
        )
        while not self.stop_event.is_set():
            try:
                with parse_lock:
                    msg = self.conn.recv_msg()
            except Exception:  # pymavlink raises many types on a garbled frame
                msg = None
            if msg is None:
                with contextlib.suppress(Exception):
                    self._on_idle(time.monotonic())
                try:
                    self.conn.select(_IDLE_POLL_S)
                except Exception:
                    time.sleep(_IDLE_POLL_S)
                continue
            now = time.monotonic()
            gate = self.tlog_gate
            caused = gate is None or gate(msg)
            if not caused:
                self.ungated_frames += 1
            if (self.tlog is not None and self.tlog_enabled and msg.get_type() != "BAD_DATA"
                    and caused):
                with contextlib.suppress(Exception):
                    self.tlog.write_frame(msg.get_msgbuf())
            try:
                self._on_message(msg, now)
            except Exception as exc:  # the receive thread must survive any frame
                self.callback_errors += 1
                self.last_callback_error = f"{msg.get_type()}: {type(exc).__name__}: {exc}"
