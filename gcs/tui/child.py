"""``python -m gcs.tui.child FD ARGS``: the flight-session process behind
:class:`gcs.tui.session.SessionAdapter` (FD: its end of a socket pair speaking
:mod:`gcs.tui.protocol`; ARGS: JSON, a :meth:`SessionConfig.to_json` plus ``parent_pid``).

It serves one :class:`gcs.tui.local.LocalSession`: each operator command on a thread of its
own; pushes ``("snap", snapshot, url)`` :data:`SNAPSHOT_HZ` times a second (and before each
reply, so the caller sees the state the command left) and ``("events", [UiEvent, ...])`` as they
come. It exits after the ``close`` command, on SIGTERM/SIGHUP, when the UI's end of the socket
closes and when its parent pid changes, each time closing the session first (Hold if setpoints
were streaming, summary written, bundled mock stopped). No Textual import.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
import time
from multiprocessing.connection import Connection
from typing import Any

from gcs.geo_origin import load_for_flight
from gcs.link import load_signing_key
from gcs.tui.local import LocalSession
from gcs.tui.protocol import RpcServer
from gcs.tui.session_config import COMMANDS, SessionConfig
from gcs.tui.view import UiEvent

__all__ = ["SNAPSHOT_HZ", "ChildServer", "serve_child"]

#: Snapshots the child pushes per second (the UI draws at 4 Hz from the latest one).
SNAPSHOT_HZ = 10.0


def _placed(config: SessionConfig) -> Any:
    """The session's mission as its flight places it (a vehicle origin read from the vehicle,
    or the bundled mock's home: :func:`gcs.geo_origin.load_for_flight`)."""
    key = None
    if config.signing_key is not None and config.url is not None:
        key = load_signing_key(config.signing_key)
    return load_for_flight(config.mission_path, config.url, dict(config.mock_options), key)


class ChildServer:
    """One :class:`LocalSession` for ``args`` served over ``conn`` (see the module docstring);
    :meth:`run` blocks until the session is closed, then ends the process."""

    def __init__(self, conn: Any, args: dict[str, Any]) -> None:
        self.conn = conn
        self.parent_pid = int(args["parent_pid"])
        config = SessionConfig.from_json(args)
        self.local = LocalSession(_placed(config), config.url,
                                  config.signing_key, config.speed, config.run_dir,
                                  dict(config.mock_options))
        self.stop = threading.Event()  # set once the session is closed
        self._closing = threading.Lock()  # held while the session closes
        self._shutting = threading.Event()  # a shutdown has begun
        self._close_asked = threading.Event()  # the UI sent "close"
        self._close_answered = threading.Event()  # ... and its reply has gone out
        self.server = RpcServer(
            conn, COMMANDS, self.local,
            on_peer_closed=self.begin_shutdown,
            handlers={"close": self._close_command},
            before_reply=self.send_snap,  # the caller sees the state the command left
            after_reply=self._replied,
        )

    # -- shutting down --------------------------------------------------------------------
    def shutdown(self) -> None:
        """Hold if streaming, summary, session closed, mock stopped (once)."""
        with self._closing:
            with contextlib.suppress(Exception):
                self.local.close()
            self.stop.set()

    def begin_shutdown(self) -> None:
        """:meth:`shutdown` on a thread of its own (from a signal handler, a failed send)."""
        if not self._shutting.is_set():
            self._shutting.set()
            threading.Thread(target=self.shutdown, name="gcs-shutdown", daemon=True).start()

    def _on_signal(self, signum: int, _frame: Any) -> None:  # SIGTERM / SIGHUP
        self.begin_shutdown()

    def _close_command(self) -> None:
        self._close_asked.set()
        self.shutdown()

    def _replied(self, name: str) -> None:
        if name == "close":
            self._close_answered.set()

    # -- pushing --------------------------------------------------------------------------
    def send(self, msg: tuple[Any, ...]) -> None:
        """Push one frame (a gone parent: :meth:`begin_shutdown`, leaving the vehicle safe; an
        unpicklable payload: a warning event instead)."""
        try:
            self.server.send(msg)
        except Exception as exc:  # noqa: BLE001 - unpicklable payload: say so instead
            with contextlib.suppress(Exception):
                self.server.send(("events", [UiEvent(None, "warning", "gcs", f"pipe: {exc!r}")]))

    def send_snap(self) -> None:
        """The session's snapshot now (taken under the send lock: never overtaken by an older
        one); nothing before the session exists."""
        s = self.local._session
        if s is None:
            return
        with contextlib.suppress(Exception), self.server.send_lock:  # no snapshot now: skip it
            self.server.send_locked(("snap", s.snapshot(), self.local.url))

    def send_events(self) -> None:
        """The session's new event-log lines, if any."""
        events = self.local.drain_events()
        if events:
            self.send(("events", events))

    def pump(self) -> None:
        """Latest snapshot at SNAPSHOT_HZ, events as they come; watches the parent pid."""
        period = 1.0 / SNAPSHOT_HZ
        while not self.stop.is_set():
            t0 = time.monotonic()
            if os.getppid() != self.parent_pid:
                self.begin_shutdown()
            self.send_events()
            self.send_snap()
            self.stop.wait(max(0.0, period - (time.monotonic() - t0)))

    # -- the process ----------------------------------------------------------------------
    def run(self) -> None:
        """Serve until the session is closed; last events and snapshot; end the process."""
        for sig in (signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, self._on_signal)
        threading.Thread(target=self.server.serve, args=(self.stop,), name="gcs-session-rx",
                         daemon=True).start()
        threading.Thread(target=self.pump, name="gcs-session-tx", daemon=True).start()
        while not self.stop.wait(0.5):
            pass
        with self._closing:  # a close in progress finishes first
            pass
        if self._close_asked.is_set():
            self._close_answered.wait(2.0)
        with contextlib.suppress(Exception):
            self.send_events()
            self.send_snap()
        with contextlib.suppress(Exception):
            self.conn.close()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)


def serve_child(conn: Any, args: dict[str, Any]) -> None:
    """The flight-session process: one :class:`LocalSession` for ``args`` (a
    :meth:`SessionConfig.to_json` plus ``parent_pid``), served over ``conn``; never returns."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the UI's; we end with it
    ChildServer(conn, args).run()


if __name__ == "__main__":
    serve_child(Connection(int(sys.argv[1])), json.loads(sys.argv[2]))
