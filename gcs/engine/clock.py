"""Vehicle-time guards: how long the engine waits for the vehicle, and when it gives up.

Vehicle time (``time_boot_ms`` of the vehicle's messages) is authoritative. A wait for
``budget_s`` seconds of vehicle time expires when

* the vehicle's clock has advanced ``budget_s`` past the start of the wait, or
* the link is dead in wall time: no message carrying vehicle time for more than
  ``dead_wall_s`` wall seconds (:func:`gcs.safety.link_dead_wall_s`, unscaled).

A vehicle whose clock stops (a stalled SITL or mock freezes its world, then continues) thus
never fails a wait by the stop alone, and a vehicle running ``--speed K`` faster than real
time is waited for in its own time. Pure functions of numbers: no I/O, no clock reads.
"""

from __future__ import annotations

from dataclasses import dataclass

from gcs.safety import link_dead_wall_s

#: Wall bound (s, unscaled) on any single wait, whatever the vehicle does: a wait that should
#: end within ``budget_s`` of vehicle time but sees the vehicle's clock crawl is still bounded
#: by ``budget_s / time_scale * CRAWL_FACTOR + dead bound`` (a very slow vehicle is a fault).
CRAWL_FACTOR = 20.0


@dataclass(frozen=True)
class WaitVerdict:
    """Result of :func:`wait_verdict`: ``expired`` and, when it is, ``why`` (one line)."""

    expired: bool
    why: str = ""


def wait_verdict(
    *,
    start_vehicle_ms: float,
    budget_s: float,
    vehicle_ms: float | None,
    last_rx_wall: float | None,
    start_wall: float,
    now_wall: float,
    telemetry_timeout_s: float,
    time_scale: float,
) -> WaitVerdict:
    """Has a wait of ``budget_s`` s of vehicle time, begun at vehicle time
    ``start_vehicle_ms`` (wall ``start_wall``), expired at wall ``now_wall``?

    ``vehicle_ms`` is the latest vehicle time seen (None: none yet), ``last_rx_wall`` the wall
    time it arrived (None: never). Wall times are monotonic seconds."""
    dead_s = link_dead_wall_s(telemetry_timeout_s)
    if vehicle_ms is not None and (vehicle_ms - start_vehicle_ms) / 1000.0 > budget_s:
        return WaitVerdict(True, f"{budget_s:.1f} s of vehicle time passed")
    since_rx = now_wall - (last_rx_wall if last_rx_wall is not None else start_wall)
    if since_rx > dead_s:
        return WaitVerdict(True, f"no telemetry for {since_rx:.1f} s (wall): link dead")
    crawl_s = budget_s / max(time_scale, 1e-3) * CRAWL_FACTOR + dead_s
    if now_wall - start_wall > crawl_s:
        return WaitVerdict(True, f"vehicle clock too slow ({crawl_s:.0f} s wall elapsed)")
    return WaitVerdict(False)


def telemetry_lost(
    *,
    last_state_ms: float,
    vehicle_ms: float | None,
    last_rx_wall: float | None,
    now_wall: float,
    telemetry_timeout_s: float,
) -> bool:
    """The control loop's lost-state rule: no new LOCAL_POSITION_NED for more than
    ``max(1, 2 * telemetry_timeout_s)`` s of vehicle time (other messages still carry the
    vehicle's clock forward), or nothing at all for more than the dead-link wall bound."""
    if vehicle_ms is not None and (vehicle_ms - last_state_ms) / 1000.0 > max(
        1.0, 2.0 * telemetry_timeout_s
    ):
        return True
    if last_rx_wall is None:
        return True
    return now_wall - last_rx_wall > link_dead_wall_s(telemetry_timeout_s)
