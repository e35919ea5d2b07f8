"""The station's stall watchdog, for autopilots without a stream-loss failsafe of their own.

PX4 leaves OFFBOARD by itself once setpoints stop (COM_OF_LOSS_T). ArduPilot GUIDED keeps
flying the last velocity for GUID_TIMEOUT, then hovers in GUIDED without telling anyone. So
while a setpoint stream runs (:attr:`FlightState.stream_send_vehicle_ms`, set by each send,
cleared when the stream ends or a mode is commanded), a thread of its own looks every
:data:`CHECK_PERIOD_S` and calls it a stall when

- no setpoint went out within :data:`STALL_LIMIT_S` of the vehicle's clock (the latest
  telemetry's ``time_boot_ms``, so a vehicle that freezes, or runs ``--speed K``, is judged
  in its own time): the control loop is stuck (a solve that never returns, a starved thread);
- or the watchdog itself did not run for :data:`STALL_LIMIT_S` of vehicle time (wall time
  scaled, at least :data:`MIN_GAP_WALL_S`): the whole station was stopped (SIGSTOP, a
  debugger, the machine starved it). Its telemetry then arrives as a backlog that hides the
  gap from the first rule, but the vehicle flew without setpoints all that time.

Every gap of its own above :data:`MIN_GAP_WALL_S` (wall clock only) is also kept as a station
stall (:attr:`FlightState.stalls`: when it ended, how long): the tracking loop reports it
(event ``station_stall``), the telemetry-lost rule does not count it as link silence, and
summary.json counts them (``station_stalls``).

On a stall it commands the autopilot's Hold through :meth:`Procedures.stream_stopped` (which
does nothing on PX4), once per stall; the control loop then finds the vehicle out of GUIDED
and stops the mission as for any failsafe. While the station is stopped as a whole, only the
vehicle's GUID_TIMEOUT, which the station sets to 1 s at preflight, bounds the stale command.
"""

from __future__ import annotations

import contextlib
import threading
import time

from gcs.engine.procedures import Procedures
from gcs.engine.state import FlightState

#: no setpoint for this long (vehicle s) while streaming is a stall: PX4's COM_OF_LOSS_T default
STALL_LIMIT_S = 1.0
#: how often the watchdog looks (wall s)
CHECK_PERIOD_S = 0.02
#: the watchdog's own gap counts as a station stall only above this (wall s): a busy machine
#: delays a thread by a few tens of ms without the station being stopped
MIN_GAP_WALL_S = 0.3


class StreamWatchdog:
    """Watches one session's setpoint stream (see the module docstring); a daemon thread."""

    def __init__(
        self, state: FlightState, proc: Procedures, time_scale: float, lockstep: bool = False
    ) -> None:
        self._state = state
        #: lockstep: a stopped station also stops the vehicle's world, so the watchdog's own
        #: gap is no stall (the vehicle-time rule still holds)
        self.lockstep = bool(lockstep)
        self._proc = proc
        self.limit_ms = STALL_LIMIT_S * 1000.0
        self.time_scale = max(float(time_scale), 1e-3)
        self.limit_gap_wall_s = max(STALL_LIMIT_S / self.time_scale, MIN_GAP_WALL_S)
        self.fired = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gcs-watchdog", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)

    def check(self, now_vehicle_ms: float | None, own_gap_wall_s: float = 0.0) -> bool:
        """One look: the vehicle's clock ``now_vehicle_ms`` and the wall time since this
        watchdog's previous look ``own_gap_wall_s``; True if it commanded the Hold."""
        why = ""
        with self._state.lock:
            last = self._state.stream_send_vehicle_ms
            if last is None:
                return False
            if now_vehicle_ms is not None and now_vehicle_ms - last > self.limit_ms:
                why = f"no setpoint for {(now_vehicle_ms - last) / 1000.0:.2f} s (station stalled)"
            elif own_gap_wall_s > self.limit_gap_wall_s and not self.lockstep:
                why = (
                    f"station stopped for {own_gap_wall_s * self.time_scale:.2f} s of vehicle "
                    "time (no setpoints meanwhile)"
                )
            if why:
                self._state.stream_send_vehicle_ms = None  # once per stall
        if not why:
            return False
        sent = self._proc.stream_stopped(why)
        self.fired += int(sent)
        return sent

    def _run(self) -> None:
        prev = time.monotonic()
        while not self._stop.wait(CHECK_PERIOD_S):
            now = time.monotonic()
            if now - prev > MIN_GAP_WALL_S and not self.lockstep:  # this process did not run
                with self._state.lock:
                    self._state.stalls.append((now, now - prev - CHECK_PERIOD_S))
            self._state.watchdog_wall = now
            # the link may be closing under us: never kill the thread
            with contextlib.suppress(Exception):
                self.check(self._proc.vehicle_time_ms(), now - prev)
            prev = now
