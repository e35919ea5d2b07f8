"""The one failure tail of the headless flights (gcs.engine.headless.fail_flight), shared by
``gcs run --headless`` and ``gcs identify --fly``: what is recorded, what result, and when the
vehicle is aborted (Hold, then land) — on a recording stand-in for the session."""

from __future__ import annotations

from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

import pytest

from gcs.engine.headless import fail_flight
from gcs.engine.types import Result, SessionError
from gcs.link import LinkError


@dataclass
class _Snap:
    armed: bool
    link_status: str


@dataclass
class _Session:
    armed: bool = True
    link_status: str = "connected"
    abort_error: Exception | None = None
    notes: list[tuple[str, str, str]] = field(default_factory=list)
    aborts: list[str] = field(default_factory=list)

    def snapshot(self) -> _Snap:
        return _Snap(self.armed, self.link_status)

    def note(self, kind: str, message: str, severity: str = "info") -> None:
        self.notes.append((kind, message, severity))

    def abort(self, reason: str = "") -> Future[Any]:
        self.aborts.append(reason)
        fut: Future[Any] = Future()
        if self.abort_error is not None:
            fut.set_exception(self.abort_error)
        else:
            fut.set_result(None)
        return fut


@pytest.mark.parametrize("exc", [SessionError("arm refused"), LinkError("link lost")])
def test_a_failed_command_aborts_an_airborne_vehicle(exc: Exception) -> None:
    s = _Session()
    result, reason = fail_flight(s, exc, "", True, "run")  # type: ignore[arg-type]
    assert result == Result.ABORTED and reason == str(exc)
    assert s.aborts == [str(exc)]
    assert s.notes == [("failed", f"run failed: {exc}", "critical")]
    # a reason set before (e.g. the preflight's) is kept
    s = _Session()
    result, reason = fail_flight(s, exc, "preflight failed: x", False, "identification flight")
    assert result == Result.FAILED and reason == "preflight failed: x" and not s.aborts
    assert s.notes[0][1] == f"identification flight failed: {exc}"


def test_no_abort_without_a_link_or_on_the_ground() -> None:
    s = _Session(link_status="lost")
    assert fail_flight(s, SessionError("x"), "", True, "run")[0] == Result.ABORTED
    assert not s.aborts
    s = _Session(armed=False)
    assert fail_flight(s, SessionError("x"), "", True, "run")[0] == Result.ABORTED
    assert not s.aborts


def test_an_internal_error_is_recorded_with_its_traceback_and_lands() -> None:
    s = _Session(link_status="lost")  # armed is enough: the abort may still get through
    try:
        raise KeyError("boom")
    except KeyError as exc:
        result, reason = fail_flight(s, exc, "ignored", True, "run")
    assert result == Result.FAILED and reason == "internal error: KeyError('boom')"
    assert s.aborts == [reason]
    kind, msg, sev = s.notes[0]
    assert kind == "failed" and sev == "critical" and "Traceback" in msg and "boom" in msg


def test_a_failed_abort_is_appended_to_the_reason() -> None:
    s = _Session(abort_error=RuntimeError("LAND not confirmed"))
    result, reason = fail_flight(s, LinkError("gone"), "", True, "run")
    assert result == Result.ABORTED
    assert reason == "gone; abort landing failed: LAND not confirmed"
