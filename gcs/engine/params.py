"""The vehicle parameters a flight changed, and setting them back once the vehicle is down.

The autopilot's preflight may change parameters (ArduPilot: GUID_TIMEOUT, so that a stalled
setpoint stream stops the vehicle soon). :class:`ChangedParams` keeps, per parameter, the
value before the first change and whether it was set back: PARAM_SET confirmed by the
PARAM_VALUE the vehicle answers with, within 1e-3 of the old value. Each parameter is set
back at most once; an event says what happened to each.
"""

from __future__ import annotations

from collections.abc import Mapping

from gcs.engine.procedures import EmitFn
from gcs.link import VehicleLink


class ChangedParams:
    """Changed parameters of one flight. ``restore``: False leaves them as set (the operator
    asked: ``--keep-guid-timeout``); ``time_scale``: the vehicle's speed factor (the PARAM_SET
    wait is one vehicle second, at least 0.5 s of wall time)."""

    def __init__(self, emit: EmitFn, time_scale: float, restore: bool = True) -> None:
        self._emit = emit
        self._time_scale = max(float(time_scale), 1e-3)
        self.restore = bool(restore)
        #: name -> value before the first change
        self.changed: dict[str, float] = {}
        #: name -> True once set back to its old value (confirmed), False if that failed or
        #: was not asked
        self.restored: dict[str, bool] = {}

    def note(self, changed: Mapping[str, float]) -> None:
        """The autopilot changed these (name -> old value); a second change keeps the first
        old value."""
        for name, old in changed.items():
            self.changed.setdefault(name, float(old))

    def set_back(self, link: VehicleLink | None) -> None:
        """Set every changed parameter not yet handled back to its old value over ``link``
        (None: nothing to do), or, with ``restore`` False, mark it left as set."""
        todo = {k: v for k, v in self.changed.items() if k not in self.restored}
        if link is None or not todo:
            return
        if not self.restore:
            for name, value in todo.items():
                self.restored[name] = False
                self._emit("param", f"{name} left as set (was {value:g}): --keep-guid-timeout")
            return
        for name, value in todo.items():
            got = link.set_param(name, value, timeout_wall_s=max(0.5, 1.0 / self._time_scale))
            ok = got is not None and abs(got - value) < 1e-3
            self.restored[name] = ok
            if ok:
                self._emit("param", f"{name} restored to {value:g}")
            else:
                self._emit("param", f"{name} NOT restored to {value:g} (reports {got})", "warning")
