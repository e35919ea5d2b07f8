"""The typed messages between the flight session and the screen of ``gcs fly``: Textual
:class:`~textual.message.Message` subclasses, posted (thread-safely, with ``post_message``) to
the :class:`gcs.tui.app.GroundStationApp` and handled there by ``on_<name>`` methods.

* :class:`ViewUpdated` and :class:`EventsArrived` come from the session: the
  :class:`gcs.tui.session.SessionAdapter`'s receive thread posts one per frame the flight
  process pushes (its snapshot, as a :class:`gcs.tui.view.FlightView`; its event-log lines).
  A :class:`ViewUpdated` still queued is superseded by the next one of the same session
  (:meth:`ViewUpdated.can_replace`: only the latest state is drawn).
* :class:`CommandFinished` comes from the worker thread of an operator command (a
  :class:`Job`) once the session has answered it: its value or its error.

Every session message names its ``session``: the app drops those of a session it has closed
(after another mission was loaded). Units and frames: see :mod:`gcs.tui.view`.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any

from textual.message import Message

from gcs.tui.view import FlightView, UiEvent

__all__ = [
    "EXCLUSIVE_JOBS",
    "CommandFinished",
    "EventsArrived",
    "Job",
    "SessionMessage",
    "ViewUpdated",
]


class Job(StrEnum):
    """An operator command the app runs on a worker thread; the value is its label in the
    event log ("arm ...", "arm: done", "arm failed: ...")."""

    CONNECT = "connect + preflight"
    ARM = "arm"
    TAKEOFF = "take off"
    MISSION = "mission"
    PAUSE = "pause (hold)"
    RESUME = "resume"
    LAND = "land"
    ABORT = "ABORT (hold, then land)"
    LAND_AND_QUIT = "land, then quit"
    HOLD_AND_QUIT = "hold, then quit"


#: Jobs that run one at a time (the app refuses another while one runs: ``busy``); the others
#: (pause, resume, land, abort, the quit choices) may interrupt them.
EXCLUSIVE_JOBS = frozenset({Job.CONNECT, Job.ARM, Job.TAKEOFF, Job.MISSION})


class SessionMessage(Message):
    """A message from one flight session (``session``: the object that posted it)."""

    def __init__(self, session: Any) -> None:
        super().__init__()
        self.session = session


class ViewUpdated(SessionMessage):
    """The session's latest state as the panels show it (``view``); posted for every snapshot
    the flight process pushes (10 Hz, and after each command)."""

    def __init__(self, session: Any, view: FlightView) -> None:
        super().__init__(session)
        self.view = view

    def can_replace(self, message: Message) -> bool:
        """A newer view of the same session supersedes this one while both are queued."""
        return isinstance(message, ViewUpdated) and message.session is self.session


class EventsArrived(SessionMessage):
    """Event-log lines of the session, oldest first: the vehicle's STATUSTEXT, safety events,
    mode and link changes, and the session pipe's own failures."""

    def __init__(self, session: Any, events: tuple[UiEvent, ...]) -> None:
        super().__init__(session)
        self.events = events


class CommandFinished(Message):
    """The operator command ``job`` has ended: with ``result`` (its value; None for commands
    without one) or with ``error`` (a :class:`gcs.tui.protocol.CommandRefused`, a
    :class:`gcs.tui.protocol.CommandInterrupted`, or any other exception it raised)."""

    def __init__(self, job: Job, result: Any = None, error: BaseException | None = None) -> None:
        super().__init__()
        self.job = job
        self.result = result
        self.error = error
