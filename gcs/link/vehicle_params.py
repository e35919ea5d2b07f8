"""The parameter protocol's part of :class:`gcs.link.vehicle.VehicleLink`: one parameter by
name, several at once (batched PARAM_REQUEST_READs), PARAM_SET read back. Values as sent (a
float; :mod:`gcs.params.wire` decodes integer encodings). Timeouts are wall s, vehicle s in
lockstep. A mixin over the link's own state, set up by ``VehicleLink.__init__``; the whole
parameter list is :class:`gcs.params.client.ParamClient`'s."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

from gcs.link.telemetry import TelemetryState
from gcs.link.wire import mavlink


class ParamsMixin:
    """Parameters for :class:`~gcs.link.vehicle.VehicleLink` (see the module docstring)."""

    _ls: Any
    _state: TelemetryState
    _transport: Any
    _cond: Any
    _params: dict[str, tuple[float, float]]

    def _wait_param(self, name: str, after_wall: float, timeout_wall_s: float) -> float | None:
        if self._ls is not None:

            def fresh(_s: TelemetryState) -> bool:
                got = self._params.get(name)
                return got is not None and got[1] >= after_wall

            self._ls_wait(fresh, timeout_wall_s * 1000.0)
            got = self._params.get(name)
            return got[0] if got is not None and got[1] >= after_wall else None
        deadline = time.monotonic() + timeout_wall_s
        with self._cond:
            while True:
                got = self._params.get(name)
                if got is not None and got[1] >= after_wall:
                    return got[0]
                left = deadline - time.monotonic()
                if left <= 0 or self._stopped:
                    return None
                self._cond.wait(min(left, 0.05))

    def get_param(
        self, name: str, *, timeout_wall_s: float = 1.0, retries: int = 2
    ) -> float | None:
        """Read a vehicle parameter: PARAM_REQUEST_READ by name, answered by PARAM_VALUE
        (value as sent, a float). None when no answer came after ``retries`` re-sends."""
        st = self._state
        pid = name.encode("ascii")
        return self._param_exchange(
            name,
            lambda mav: mav.param_request_read_send(st.vehicle_sysid, st.vehicle_compid, pid, -1),
            timeout_wall_s,
            retries,
        )

    def get_params(
        self, names: Sequence[str], *, timeout_wall_s: float = 1.0, retries: int = 2,
        batch: int = 10,
    ) -> dict[str, float | None]:
        """Read several parameters at once: up to ``batch`` PARAM_REQUEST_READs in flight
        (ArduPilot queues 20 and drops the rest), one wait of ``timeout_wall_s`` for each
        batch, then re-sends for the unanswered, up to ``retries`` times. A vehicle that
        answers none of them costs ``(retries + 1) * timeout_wall_s`` per batch, not per
        name. name -> value as sent (None: never answered). Timeouts are vehicle seconds
        in lockstep."""
        out: dict[str, float | None] = dict.fromkeys(names)
        st = self._state
        for _ in range(retries + 1):
            missing = [n for n, v in out.items() if v is None]
            if not missing:
                break
            for i in range(0, len(missing), max(1, batch)):
                chunk = missing[i : i + max(1, batch)]
                t_send = time.monotonic()
                for n in chunk:
                    pid = n.encode("ascii")
                    self._sent()
                    self._transport.send(
                        lambda mav, pid=pid: mav.param_request_read_send(
                            st.vehicle_sysid, st.vehicle_compid, pid, -1
                        )
                    )
                deadline = t_send + timeout_wall_s
                for n in chunk:
                    left = (timeout_wall_s if self._ls is not None
                            else max(0.0, deadline - time.monotonic()))
                    out[n] = self._wait_param(n, t_send, left)
        return out

    def set_param(
        self, name: str, value: float, *, timeout_wall_s: float = 1.0, retries: int = 2
    ) -> float | None:
        """Set a REAL32 vehicle parameter with PARAM_SET; returns the value the vehicle's
        PARAM_VALUE then reports (compare it: a vehicle may clamp or refuse), None when no
        PARAM_VALUE came after ``retries`` re-sends."""
        st = self._state
        pid = name.encode("ascii")
        return self._param_exchange(
            name,
            lambda mav: mav.param_set_send(
                st.vehicle_sysid,
                st.vehicle_compid,
                pid,
                float(value),
                mavlink.MAV_PARAM_TYPE_REAL32,
            ),
            timeout_wall_s,
            retries,
        )

    def _param_exchange(
        self, name: str, send: Callable[[Any], None], timeout_wall_s: float, retries: int
    ) -> float | None:
        """Send (``send(mav)``) and wait for the PARAM_VALUE of ``name`` that came after the
        send; again up to ``retries`` times. Its value, or None."""
        for _ in range(retries + 1):
            t_send = time.monotonic()
            self._sent()
            self._transport.send(send)
            value = self._wait_param(name, t_send, timeout_wall_s)
            if value is not None:
                return value
        return None
