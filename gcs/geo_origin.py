"""The geographic origin of a mission: read from the vehicle at connect, and described.

``[origin] source = "home_position"`` or ``"gps_global_origin"`` names the vehicle's own
origin. :func:`read_vehicle_origin` asks the vehicle for it over MAVLink (MAV_CMD_REQUEST_
MESSAGE for HOME_POSITION (242) or GPS_GLOBAL_ORIGIN (49), also taking one it streams) on a
short connection of its own, *before* the flight session binds the link; :func:`resolve_at_
connect` then loads the mission with it (``gcs.mission.load_mission(path, origin=...)``), so
every geographic point is placed in the vehicle's local frame. On PX4 LOCAL_POSITION_NED is
relative to GPS_GLOBAL_ORIGIN (the EKF origin), which is therefore the exact choice there;
HOME_POSITION is where the vehicle armed (the same point on SITL and on the bundled mock).
"""

from __future__ import annotations

import os
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from controller.geodetic import GeoPoint, enu_to_geo
from gcs.mission import Mission, MissionError, load_mission
from gcs.mission_geo import OriginSource

#: MAVLink message ids of the two origins.
_MSG_ID = {OriginSource.HOME_POSITION: 242, OriginSource.GPS_GLOBAL_ORIGIN: 49}
_MSG_NAME = {OriginSource.HOME_POSITION: "HOME_POSITION",
             OriginSource.GPS_GLOBAL_ORIGIN: "GPS_GLOBAL_ORIGIN"}
MAV_CMD_REQUEST_MESSAGE = 512
#: Wall seconds to wait for the vehicle's origin at connect: an estimator tells its origin
#: only once it has one (ArduCopter SITL ~40 s after boot, its GPS and EKF settling).
ORIGIN_TIMEOUT_S = 90.0
#: Wall seconds to hear the vehicle at all (its first HEARTBEAT) before giving up.
HEARD_TIMEOUT_S = 10.0
#: Wall seconds of silence after the first HEARTBEAT before ``say`` is told we are waiting.
_WAIT_NOTE_S = 3.0
#: The bundled sitl-mock's default home (PX4 SITL's): lat, lon (deg), alt (m AMSL).
MOCK_HOME = (47.397742, 8.545594, 488.0)


class OriginError(RuntimeError):
    """The vehicle did not tell its origin (one line: which message, how long we waited)."""


def origin_from_message(msg: object) -> GeoPoint:
    """A HOME_POSITION or GPS_GLOBAL_ORIGIN message -> GeoPoint (degE7, mm AMSL -> deg, m)."""
    return GeoPoint(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)  # type: ignore[attr-defined]


def read_vehicle_origin(url: str, source: OriginSource, timeout_s: float = ORIGIN_TIMEOUT_S,
                        signing_key: bytes | None = None, target_system: int = 1,
                        say: Callable[[str], None] | None = None) -> GeoPoint:
    """Connect to ``url`` (a pymavlink connection string), ask for the ``source`` message
    every second until it arrives, return it as a :class:`GeoPoint`; :class:`OriginError`
    after ``timeout_s`` wall seconds, or after :data:`HEARD_TIMEOUT_S` when no HEARTBEAT
    came at all (nobody there). ``say`` (if given) is told once when the vehicle is
    heard but has not told its origin within a few seconds (its estimator has none yet).
    The connection is closed before returning."""
    if source not in _MSG_ID:
        raise ValueError(f"not a vehicle origin: {source}")
    os.environ["MAVLINK20"] = "1"
    # lazy: mavutil (~0.5 s, its default dialect) only to ask a vehicle; `gcs check` and
    # `gcs report` load this module and ask none
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(url, source_system=255, source_component=190,
                                      dialect="common")
    try:
        if signing_key is not None:
            conn.setup_signing(signing_key, sign_outgoing=True)
        name, deadline, asked = _MSG_NAME[source], time.monotonic() + timeout_s, -1e9
        heard, first_heard, noted = False, 0.0, say is None
        started = time.monotonic()
        while time.monotonic() < deadline:
            if not heard and time.monotonic() - started > min(HEARD_TIMEOUT_S, timeout_s):
                break
            if heard and not noted and time.monotonic() - first_heard > _WAIT_NOTE_S:
                noted = True
                say(f"waiting for the vehicle's {name} (its estimator has no origin yet; "  # type: ignore[misc]
                    f"up to {timeout_s:g} s)")
            if heard and time.monotonic() - asked >= 1.0:
                conn.mav.command_long_send(target_system, 1, MAV_CMD_REQUEST_MESSAGE, 0,
                                           _MSG_ID[source], 0, 0, 0, 0, 0, 0)
                asked = time.monotonic()
            msg = conn.recv_match(type=["HEARTBEAT", name], blocking=True, timeout=0.2)
            if msg is None:
                continue
            if msg.get_type() == "HEARTBEAT":
                if not heard:
                    heard, first_heard = True, time.monotonic()
                continue
            if msg.get_srcSystem() == target_system:
                return origin_from_message(msg)
        if not heard:
            raise OriginError(f"no vehicle at {url}: no HEARTBEAT within "
                              f"{min(HEARD_TIMEOUT_S, timeout_s):g} s (asked for its {name})")
        raise OriginError(f"no {name} from the vehicle at {url} within {timeout_s:g} s")
    finally:
        conn.close()


def vehicle_source(path: str | Path) -> OriginSource | None:
    """The vehicle origin the mission at ``path`` asks for (``[origin] source = ...``), or
    None (a local mission, a fixed origin, or a file :func:`load_mission` will refuse)."""
    try:
        sec = tomllib.loads(Path(path).read_text(encoding="utf-8")).get("origin")
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None
    src = sec.get("source") if isinstance(sec, dict) else None
    if src not in (OriginSource.HOME_POSITION, OriginSource.GPS_GLOBAL_ORIGIN):
        return None
    return OriginSource(src)


def resolve_at_connect(path: str | Path, url: str, timeout_s: float = ORIGIN_TIMEOUT_S,
                       signing_key: bytes | None = None) -> Mission:
    """Load the mission at ``path``; when its ``[origin]`` names a vehicle source, read it
    from the vehicle at ``url`` first (:func:`read_vehicle_origin`) and place the mission's
    geographic points with it. Raises MissionError (invalid file) or OriginError."""
    src = vehicle_source(path)
    if src is None:
        return load_mission(path)  # load_mission words any error
    origin = read_vehicle_origin(url, src, timeout_s, signing_key)
    return load_mission(path, origin=origin)


def load_for_flight(path: str | Path, url: str | None, mock_options: dict[str, Any],
                    signing_key: bytes | None = None, timeout_s: float = ORIGIN_TIMEOUT_S,
                    say: Callable[[str], None] | None = None) -> Mission:
    """The mission at ``path`` as a flight places it: one whose ``[origin]`` is the vehicle's
    is placed at that origin, read from the vehicle at ``url`` (before the flight's link
    opens) or, on the bundled mock (``url`` None), the mock's home for ``mock_options``
    (:func:`mock_home`). MissionError for a refused file (a point too far from that origin
    included); OriginError when the vehicle does not tell it; ValueError for a bad ``home``."""
    src = vehicle_source(path)
    if src is None:
        return load_mission(path)
    if url is None:
        return load_mission(path, origin=mock_home(mock_options))
    return load_mission(path, origin=read_vehicle_origin(url, src, timeout_s, signing_key,
                                                         say=say))


def mock_home(mock_options: dict[str, Any]) -> GeoPoint:
    """The bundled sitl-mock's home for these options (``home`` = "LAT,LON,ALT", default
    PX4 SITL's :data:`MOCK_HOME`): what it reports as HOME_POSITION and GPS_GLOBAL_ORIGIN, so
    a vehicle-origin mission flown on it is placed there. ValueError for a malformed home."""
    home = mock_options.get("home")
    if home is None:
        return GeoPoint(*MOCK_HOME)
    return parse_origin_arg(home if isinstance(home, str) else ",".join(map(str, home)))


def recorded_origin(summary: dict[str, Any]) -> GeoPoint | None:
    """The origin a run was flown with, from its summary.json (``origin``), or None."""
    o = summary.get("origin")
    if not isinstance(o, dict):
        return None
    try:
        return GeoPoint(float(o["lat"]), float(o["lon"]), float(o["alt"]))
    except (KeyError, TypeError, ValueError):
        return None


def parse_origin_arg(text: str) -> GeoPoint:
    """``"LAT,LON,ALT"`` (degrees, degrees, m AMSL) -> GeoPoint; ValueError saying why."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 3:
        raise ValueError(f"an origin is LAT,LON,ALT (degrees, degrees, m AMSL), got {text!r}")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"an origin is three numbers LAT,LON,ALT, got {text!r}") from None
    return GeoPoint(lat, lon, alt)


def describe_origin(mission: Mission) -> list[str]:
    """``gcs check``'s lines: the origin (or that the mission is local ENU) and the local
    extent of the reference, the fences, the obstacles and the rally points (ENU m), with the
    extent's corners in lat/lon when there is an origin."""
    if mission.origin is None:
        lines = ["origin: none (a local-ENU mission: metres from where the vehicle stands)"]
    else:
        o = mission.origin
        lines = [f"origin: lat {o.lat:.7f}, lon {o.lon:.7f}, alt {o.alt:.2f} m AMSL "
                 f"({mission.origin_source}); local frame ENU by PX4's azimuthal-equidistant "
                 "projection"]
    T = float(mission.plan.track_duration_s)
    ref = np.asarray(mission.reference.sample_many(np.linspace(0.0, T, 400)).eta[:, 0:3])
    pts = [ref, np.zeros((1, 3))]
    for f in mission.safety.fences:
        xy = f.polygon if f.polygon is not None else f.center + f.radius * np.array(
            [[1, 0], [-1, 0], [0, 1], [0, -1]])
        pts.append(np.column_stack([xy, np.zeros(len(xy))]))
    pts += [np.asarray([ob.center]) for ob in mission.obstacles]
    if mission.rally:
        pts.append(np.asarray(mission.rally))
    allp = np.vstack(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    lines.append(f"local extent: x {lo[0]:.1f}..{hi[0]:.1f} m, y {lo[1]:.1f}..{hi[1]:.1f} m, "
                 f"z {ref[:, 2].min():.1f}..{ref[:, 2].max():.1f} m (reference, fences, "
                 f"obstacles, rally points); {len(mission.safety.fences)} fence(s), "
                 f"{len(mission.rally)} rally point(s)")
    if mission.origin is not None:
        sw = enu_to_geo(mission.origin, np.array([lo[0], lo[1], 0.0]))
        ne = enu_to_geo(mission.origin, np.array([hi[0], hi[1], 0.0]))
        lines.append(f"  on the map: SW corner {sw[0]:.7f}, {sw[1]:.7f}; NE corner "
                     f"{ne[0]:.7f}, {ne[1]:.7f}")
    return lines


__all__ = ["MissionError", "OriginError", "describe_origin", "origin_from_message",
           "parse_origin_arg", "read_vehicle_origin", "resolve_at_connect"]
