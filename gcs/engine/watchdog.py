"""The station's stall watchdog, for autopilots without a stream-loss failsafe of their own.

PX4 leaves OFFBOARD by itself once setpoints stop (COM_OF_LOSS_T). ArduPilot GUIDED keeps
flying the last velocity for GUID_TIMEOUT, then hovers in GUIDED without telling anyone. So
while a setpoint stream runs (:attr:`FlightState.stream_send_vehicle_ms`, set by each send,
cleared when the stream ends or a mode is commanded), a thread of its own checks that a
setpoint went out within :data:`STALL_LIMIT_S` of the vehicle's clock (the latest telemetry's
``time_boot_ms``: what the vehicle lived through, so a vehicle that freezes, or a vehicle
running ``--speed K``, is judged in its own time); if not (the control loop is stuck: a solve
that never returns, a starved thread, the process resumed after a stop), it commands the
autopilot's Hold through :meth:`Procedures.stream_stopped` (which does nothing on PX4), once
per stall. The control loop then finds the vehicle out of GUIDED and stops the mission as for
any failsafe. A process stopped as a whole (SIGSTOP, a debugger) stops this thread too: until
it runs again only the vehicle's GUID_TIMEOUT, which the station sets to 1 s at preflight,
bounds the stale command.
"""

from __future__ import annotations

import threading

from gcs.engine.procedures import FlightState, Procedures

#: no setpoint for this long (vehicle s) while streaming is a stall: PX4's COM_OF_LOSS_T default
STALL_LIMIT_S = 1.0
#: how often the watchdog looks (wall s)
CHECK_PERIOD_S = 0.02


class StreamWatchdog:
    """Watches one session's setpoint stream (see the module docstring); a daemon thread."""

    def __init__(self, state: FlightState, proc: Procedures) -> None:
        self._state = state
        self._proc = proc
        self.limit_ms = STALL_LIMIT_S * 1000.0
        self.fired = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gcs-watchdog", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)

    def check(self, now_vehicle_ms: float | None) -> bool:
        """One look at the vehicle's clock ``now_vehicle_ms``; True if it commanded the Hold."""
        if now_vehicle_ms is None:
            return False
        with self._state.lock:
            last = self._state.stream_send_vehicle_ms
            stalled = last is not None and now_vehicle_ms - last > self.limit_ms
            if stalled:
                self._state.stream_send_vehicle_ms = None  # once per stall
        if not stalled:
            return False
        assert last is not None
        gap_s = (now_vehicle_ms - last) / 1000.0
        sent = self._proc.stream_stopped(f"no setpoint for {gap_s:.2f} s (station stalled)")
        self.fired += int(sent)
        return sent

    def _run(self) -> None:
        while not self._stop.wait(CHECK_PERIOD_S):
            try:
                self.check(self._proc.vehicle_time_ms())
            except Exception:  # the link may be closing under us: never kill the thread
                continue
