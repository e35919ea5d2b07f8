"""Whether the station keeps up with its fleet: every vehicle's late steps watched while it
flies, said when they start, and summed up in the fleet's record.

A step is late (a missed deadline, :mod:`gcs.engine.tracking`) when the loop's own latency,
state received -> setpoint ready, exceeds one control period in vehicle time; the loop then
flies the certified fallback at the newest state, which a fleet vehicle's controller guards
against its neighbours (:class:`gcs.fleet.board.FleetController`). Late steps in a fleet mean
the station is overloaded (its threads wait for the GIL or a core): :class:`OverloadWatch`
notes a ``station_overloaded`` event on the vehicle's session (events.jsonl, the fleet TUI's
log) when its late steps start, again after ``QUIET_S`` wall s without one, and
:func:`overload_summary` is the fleet summary's ``overload`` block. In lockstep no step is
late (the world waits for it), so nothing is said."""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from typing import Any

from gcs.events import EventKind, Severity

#: Wall period of the watch (s).
WATCH_PERIOD_S = 0.25
#: Wall s without a late step after which the next one is said again (a new episode).
QUIET_S = 5.0


class OverloadWatch:
    """Polls ``late_count(name)`` (the vehicle's missed deadlines so far) for each name every
    :data:`WATCH_PERIOD_S` on its own thread; ``note(name, kind, message, severity)`` adds the
    event. ``episodes[name]``: how many times its late steps started."""

    def __init__(
        self,
        names: list[str],
        late_count: Callable[[str], int],
        note: Callable[[str, EventKind, str, Severity], None],
        *,
        clock: Callable[[], float],
    ) -> None:
        self._names = list(names)
        self._late_count = late_count
        self._note = note
        self._clock = clock
        self.episodes: dict[str, int] = dict.fromkeys(names, 0)
        self._seen: dict[str, int] = dict.fromkeys(names, 0)
        self._last_late: dict[str, float | None] = dict.fromkeys(names, None)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fleet-overload", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)

    def check(self) -> None:
        """One look at every vehicle's late steps (any thread; the watch's own calls it)."""
        now = self._clock()
        for name in self._names:
            try:
                n = int(self._late_count(name))
            except Exception:  # a session not yet built, or closing
                continue
            new = n - self._seen[name]
            if new <= 0:
                continue
            self._seen[name] = n
            last = self._last_late[name]
            self._last_late[name] = now
            if last is not None and now - last < QUIET_S:
                continue
            self.episodes[name] += 1
            self._note(
                name, EventKind.STATION_OVERLOADED,
                f"{name}: {new} step(s) late ({n} in all): the station is not keeping up; "
                "late steps fly the fallback, guarded against the neighbours",
                Severity.WARNING,
            )

    def _run(self) -> None:
        while not self._stop.wait(WATCH_PERIOD_S):
            self.check()


def overload_summary(
    vehicles: Mapping[str, Mapping[str, Any]], episodes: Mapping[str, int]
) -> dict[str, Any]:
    """The fleet summary's ``overload`` block from every vehicle's summary: ``overloaded``
    (any vehicle had a late step), per vehicle ``missed_deadlines``, ``late_share`` (late steps
    / control steps, None without steps) and ``episodes`` (times the watch said it)."""
    late = {n: int(s.get("missed_deadlines") or 0) for n, s in vehicles.items()}
    steps = {n: s.get("steps") for n, s in vehicles.items()}
    return {
        "overloaded": any(v > 0 for v in late.values()),
        "missed_deadlines": late,
        "late_share": {
            n: (round(late[n] / steps[n], 4) if isinstance(steps[n], int) and steps[n] else None)
            for n in late
        },
        "episodes": {n: int(episodes.get(n, 0)) for n in late},
    }
