"""The mock's simulated clock: ``speed`` simulated seconds per wall second, and it never jumps.

Each loop iteration (a "wall tick") may advance simulated time by at most :func:`tick_bound`:
``speed`` x :data:`MAX_TICK_WALL_S` (the wall time one iteration may take before it counts as
late), clipped to [:data:`MIN_TICK_SIM_S`, :data:`MAX_TICK_SIM_S`]. When a tick arrives later
than that (the process was stopped, starved of CPU or swapped out), the excess wall time is
dropped: the wall reference slips and the world freezes for that long, as a lockstep SITL does
when its simulator stalls. Everything time-based in the vehicle (failsafe timers, auto-disarm,
stream schedules, --latency-ms queues) runs on simulated time, so it freezes too; the server
starts each tick at the time it last reported, so the ``time_boot_ms`` of consecutive messages
of one stream never differ by more than the bound + that stream's period.

Choice of the bound: 20 ms of wall time is far more than one iteration takes (see
docs/mock-clock.md), so the clock keeps up on an idle machine; the 250 ms cap keeps any single
advance well under the ground station's telemetry timeout (0.5 s of vehicle time) and PX4's
COM_OF_LOSS_T (1 s).
"""

from __future__ import annotations

import time
from collections.abc import Callable

#: One loop iteration may advance simulated time by the simulated equivalent of this much wall
#: time (s), within [MIN_TICK_SIM_S, MAX_TICK_SIM_S]; the rest of a late tick is dropped.
MAX_TICK_WALL_S = 0.02
MIN_TICK_SIM_S = 0.02
MAX_TICK_SIM_S = 0.25


def tick_bound(speed: float) -> float:
    """Most simulated time (s) one loop iteration may advance at ``speed``."""
    return min(max(speed * MAX_TICK_WALL_S, MIN_TICK_SIM_S), MAX_TICK_SIM_S)


class SimClock:
    """Simulated time (s) from a monotonic wall clock (``now``, s), bounded per tick.

    :meth:`begin_tick` opens a loop iteration at the current simulated time ``t_sim``;
    :meth:`target` is the simulated time to integrate to now, never more than
    ``max_tick_s`` past the tick's start. ``slips`` counts late ticks (more than ``min_slip_s``
    dropped), ``slipped_s`` sums the simulated time dropped.
    """

    def __init__(self, speed: float, max_tick_s: float | None = None,
                 now: Callable[[], float] = time.monotonic, min_slip_s: float = 1e-3) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        if max_tick_s is None:
            max_tick_s = tick_bound(speed)
        if not max_tick_s > 0:
            raise ValueError(f"max_tick_s must be > 0, got {max_tick_s}")
        self.speed = float(speed)
        self.max_tick_s = float(max_tick_s)
        self.min_slip_s = float(min_slip_s)
        self._now = now
        self.wall_start = now()
        self._wall0 = self.wall_start  # wall time at which simulated time was 0 (slips)
        self._limit = 0.0 + self.max_tick_s
        self.slips = 0
        self.slipped_s = 0.0

    def start(self, t_sim: float = 0.0) -> None:
        """(Re)start: simulated ``t_sim`` is now."""
        self.wall_start = self._now()
        self._wall0 = self.wall_start - t_sim / self.speed
        self._limit = t_sim + self.max_tick_s

    def wall_elapsed(self) -> float:
        """Wall seconds since :meth:`start` (stalls included)."""
        return self._now() - self.wall_start

    def begin_tick(self, t_sim: float) -> None:
        """A loop iteration starts with the vehicle at simulated ``t_sim`` (s)."""
        self._limit = t_sim + self.max_tick_s

    def target(self) -> float:
        """Simulated time (s) to integrate to now, capped at the tick's bound (the wall
        reference slips by the excess, so the next ticks do not try to catch up)."""
        target = (self._now() - self._wall0) * self.speed
        excess = target - self._limit
        if excess > 0.0:
            self._wall0 += excess / self.speed
            if excess > self.min_slip_s:
                self.slips += 1
            self.slipped_s += excess
            target = self._limit
        return target

    def wall_until(self, t_sim: float) -> float:
        """Wall seconds until simulated time reaches ``t_sim`` (0 if already past)."""
        return max((t_sim / self.speed + self._wall0) - self._now(), 0.0)
