"""Identification data from the autopilot's own flight logs, recognised by content (not by
file name): PX4 ULog (``.ulg``, read with pyulog) and ArduPilot DataFlash (``.bin``, read
with pymavlink's DFReader); anything else is read as a tlog (:mod:`gcs.identify.data`).

What is read (units as logged; converted by ``controller.frames`` to the paper's body FLU
velocity and CCW yaw rate, as the tlog reader does):

- ULog: ``trajectory_setpoint`` (the setpoint PX4 flew: world NED velocity m/s, yawspeed
  rad/s CW; a row without a finite velocity is a position setpoint: input unknown),
  ``vehicle_local_position`` (NED z m, vx/vy/vz m/s), ``vehicle_attitude`` (quaternion ->
  yaw), ``vehicle_angular_velocity`` (body z rate rad/s; without it the yaw's derivative),
  ``vehicle_status`` (nav_state 14 = OFFBOARD; vehicle_type 2 = fixed wing: refused).
- DataFlash: ``GUIP`` (the guided target; Type 4 = velocity, vX/vY/vZ NEU cm/s), ``XKF1``
  (EKF core 0: VN/VE/VD m/s, PD m, Yaw deg), ``RATE`` (Y the measured, YDes the desired yaw
  rate deg/s: the yaw input, as GUIP carries none), ``MODE`` (ModeNum 4 = GUIDED); an
  ``MSG`` naming ArduPlane, Rover or Sub: refused.

Samples count under the tlog reader's rules (offboard/GUIDED, a setpoint at most
``MAX_SETPOINT_AGE_S`` old, above ``MIN_HEIGHT_M`` from where the log starts, not in the first
``TAKEOFF_SKIP_S`` after lift-off). A log without a needed topic or message is refused naming
it and how long each was found; a truncated log is used up to where it stops.
"""

from __future__ import annotations

import enum
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller import frames

from .data import (
    GRID_DT,
    MAX_SETPOINT_AGE_S,
    MAX_TELEMETRY_GAP_S,
    MIN_HEIGHT_M,
    TAKEOFF_SKIP_S,
    FlightData,
    IdentifyDataError,
    InputSignal,
    Segment,
    find_tlog,
    read_flight,
)

ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_HEAD = b"\xa3\x95"
PX4_NAV_OFFBOARD = 14
PX4_VEHICLE_TYPE_FIXED_WING = 2
COPTER_GUIDED = 4
GUIP_VELOCITY = 4


class LogKind(enum.Enum):
    """What a file holds, by its first bytes."""

    TLOG = "tlog"
    ULOG = "ULog"
    DATAFLASH = "DataFlash"


def sniff(path: Path) -> LogKind:
    """The kind of ``path`` from its content; IdentifyDataError if empty or unreadable."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError as exc:
        raise IdentifyDataError(f"{path}: cannot read: {exc}") from None
    if not head:
        raise IdentifyDataError(f"{path}: empty file")
    if head.startswith(ULOG_MAGIC):
        return LogKind.ULOG
    if head.startswith(DATAFLASH_HEAD) and len(head) > 2 and head[2] == 128:
        return LogKind.DATAFLASH
    return LogKind.TLOG


def read_any(path: Path, dt: float = GRID_DT) -> FlightData:
    """A run directory (its tlog), a tlog, a ULog or a DataFlash log -> FlightData."""
    path = Path(path)
    if path.is_dir():
        return read_flight(path, dt)
    kind = sniff(find_tlog(path))
    if kind is LogKind.ULOG:
        return read_ulog(path, dt)
    if kind is LogKind.DATAFLASH:
        return read_dataflash(path, dt)
    return read_flight(path, dt)


@dataclass
class _Series:
    """What both readers extract (vehicle s; NED): state samples, setpoints, modes."""

    t: np.ndarray  # state times (n,)
    vel_ned: np.ndarray  # (n, 3) m/s
    z_ned: np.ndarray  # (n,) m
    t_att: np.ndarray  # attitude times (m,)
    yaw_ned: np.ndarray  # (m,) rad, unwrapped
    yawspeed: np.ndarray  # (m,) rad/s, CW (FRD z)
    sp_t: np.ndarray  # setpoint times (k,)
    sp_vel_ned: np.ndarray  # (k, 3) m/s, NaN: not a velocity setpoint
    sp_yawrate: np.ndarray  # (k,) rad/s CW
    mode_t: np.ndarray  # (j,)
    mode_offboard: np.ndarray  # (j,) bool


def _span(t: np.ndarray) -> str:
    return f"{(t[-1] - t[0]):.1f} s" if len(t) > 1 else ("1 sample" if len(t) else "not found")


#: mode topics are logged on change: one sample is data
_ON_CHANGE = ("vehicle_status", "MODE")


def _require(source: str, found: dict[str, np.ndarray], what: str) -> None:
    """Refuse naming every needed topic/message whose data is missing (< 10 samples; a mode
    topic: none)."""
    missing = [k for k, t in found.items() if len(t) < (1 if k in _ON_CHANGE else 10)]
    if missing:
        listing = ", ".join(f"{k} {_span(t)}" for k, t in found.items())
        raise IdentifyDataError(f"{source}: no {' / '.join(missing)} data: this {what} lacks "
                                f"what identification needs (found: {listing})")


def read_ulog(path: Path, dt: float = GRID_DT) -> FlightData:
    """A PX4 ULog -> FlightData (module docstring); IdentifyDataError with the reason."""
    from pyulog import ULog

    src = str(path)
    try:
        ulog = ULog(src, ["trajectory_setpoint", "vehicle_local_position", "vehicle_attitude",
                          "vehicle_angular_velocity", "vehicle_status"])
    except Exception as exc:  # pyulog raises assorted errors on damaged files
        raise IdentifyDataError(f"{src}: not a readable ULog: {exc}") from None
    topics = {d.name: d.data for d in ulog.data_list if d.multi_id == 0}

    def times(name: str) -> np.ndarray:
        d = topics.get(name)
        return np.zeros(0) if d is None else np.asarray(d["timestamp"], float) / 1e6

    _require(src, {n: times(n) for n in ("vehicle_local_position", "vehicle_attitude",
                                         "trajectory_setpoint", "vehicle_status")}, "ULog")
    st = topics["vehicle_status"]
    if "vehicle_type" in st and np.any(np.asarray(st["vehicle_type"]) ==
                                       PX4_VEHICLE_TYPE_FIXED_WING):
        raise IdentifyDataError(f"{src}: a fixed-wing log (vehicle_status.vehicle_type 2): "
                                "the model is a multicopter's")
    lp, att, sp = (topics["vehicle_local_position"], topics["vehicle_attitude"],
                   topics["trajectory_setpoint"])
    q = np.column_stack([att[f"q[{i}]"] for i in range(4)]).astype(float)
    yaw = np.unwrap(np.arctan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]),
                               1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2)))
    t_att = times("vehicle_attitude")
    av = topics.get("vehicle_angular_velocity")
    if av is not None and len(av["timestamp"]) >= 10:
        yawspeed = np.interp(t_att, times("vehicle_angular_velocity"),
                             np.asarray(av["xyz[2]"], float))
    else:
        yawspeed = np.gradient(yaw, t_att)
    series = _Series(
        times("vehicle_local_position"),
        np.column_stack([lp["vx"], lp["vy"], lp["vz"]]).astype(float),
        np.asarray(lp["z"], float), t_att, yaw, yawspeed, times("trajectory_setpoint"),
        np.column_stack([sp[f"velocity[{i}]"] for i in range(3)]).astype(float),
        np.asarray(sp["yawspeed"], float), times("vehicle_status"),
        np.asarray(st["nav_state"]) == PX4_NAV_OFFBOARD)
    return _build(src, series, dt)


def _dataflash_messages(path: Path) -> dict[str, list[dict]]:
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import DFReader

    out: dict[str, list[dict]] = {k: [] for k in ("XKF1", "RATE", "GUIP", "MODE", "MSG")}
    try:
        r = DFReader.DFReader_binary(str(path))
        while (m := r.recv_match(type=list(out))) is not None:
            d = m.to_dict()
            if m.get_type() == "XKF1" and int(d.get("C", 0)) != 0:
                continue
            out[m.get_type()].append(d)
    except Exception as exc:  # DFReader raises assorted errors on damaged files
        raise IdentifyDataError(f"{path}: not a readable DataFlash log: {exc}") from None
    return out


def read_dataflash(path: Path, dt: float = GRID_DT) -> FlightData:
    """An ArduPilot DataFlash log -> FlightData (module docstring); IdentifyDataError."""
    src = str(path)
    msgs = _dataflash_messages(path)
    for text in (str(d.get("Message", "")) for d in msgs["MSG"]):
        if text.startswith(("ArduPlane", "ArduRover", "ArduSub", "Rover", "Blimp")):
            raise IdentifyDataError(f"{src}: a log of {text.split()[0]} (MSG '{text}'): the "
                                    "model is a multicopter's")

    def times(kind: str) -> np.ndarray:
        return np.array([d["TimeUS"] for d in msgs[kind]], float) / 1e6

    _require(src, {k: times(k) for k in ("XKF1", "RATE", "GUIP", "MODE")}, "DataFlash log")
    k = {c: np.array([d[c] for d in msgs["XKF1"]], float) for c in ("VN", "VE", "VD", "PD",
                                                                      "Yaw")}
    t_rate = times("RATE")
    rate_y = np.radians([d["Y"] for d in msgs["RATE"]])
    rate_ydes = np.radians([d["YDes"] for d in msgs["RATE"]])
    g = msgs["GUIP"]
    sp_t = times("GUIP")
    vel = np.array([[d["vX"] / 100.0, d["vY"] / 100.0, -d["vZ"] / 100.0]
                    if int(d["Type"]) == GUIP_VELOCITY else [math.nan] * 3 for d in g], float)
    t_x = times("XKF1")
    series = _Series(
        t_x, np.column_stack([k["VN"], k["VE"], k["VD"]]), k["PD"], t_x,
        np.unwrap(np.radians(k["Yaw"])), np.interp(t_x, t_rate, rate_y), sp_t, vel,
        np.interp(sp_t, t_rate, rate_ydes), times("MODE"),
        np.array([int(d["ModeNum"]) == COPTER_GUIDED for d in msgs["MODE"]]))
    return _build(src, series, dt)


def _inputs(s: _Series, dt: float) -> InputSignal:
    """Body FLU commands from world NED setpoints, turned with the yaw on the grid."""
    events_t: list[float] = []
    events_u: list[np.ndarray] = []
    nan4 = np.full(4, np.nan)
    for k in range(len(s.sp_t)):
        t_k = float(s.sp_t[k])
        v, r = s.sp_vel_ned[k], float(s.sp_yawrate[k])
        if not (np.all(np.isfinite(v)) and math.isfinite(r)):
            events_t.append(t_k)
            events_u.append(nan4)
            continue
        t_end = float(s.sp_t[k + 1]) if k + 1 < len(s.sp_t) else float(s.t[-1])
        for tl in np.concatenate([[t_k], np.arange(math.ceil(t_k / dt) * dt, t_end, dt)]):
            psi = frames.yaw_ned_to_enu(float(np.interp(tl, s.t_att, s.yaw_ned)))
            events_t.append(float(tl))
            events_u.append(frames.local_ned_velocity_to_command(v, r, psi))
    return InputSignal(np.array(events_t), np.array(events_u))


def _build(source: str, s: _Series, dt: float) -> FlightData:
    """The tlog reader's grid and validity rules on the series of an onboard log."""
    if not np.any(-(s.z_ned - s.z_ned[0]) >= MIN_HEIGHT_M):
        raise IdentifyDataError(f"{source}: the vehicle never flew (never {MIN_HEIGHT_M} m "
                                "above where the log starts)")
    inp = _inputs(s, dt)
    t = np.arange(math.ceil(s.t[0] / dt) * dt, s.t[-1], dt)
    vel = np.column_stack([np.interp(t, s.t, s.vel_ned[:, c]) for c in range(3)])
    height = -(np.interp(t, s.t, s.z_ned) - s.z_ned[0])
    yaw = np.interp(t, s.t_att, s.yaw_ned)
    yawspeed = np.interp(t, s.t_att, s.yawspeed)
    v = np.array([frames.state_from_ned(np.zeros(3), vel[n], float(yaw[n]),
                                        float(yawspeed[n]))[4:8] for n in range(len(t))])
    nxt = np.clip(np.searchsorted(s.t, t), 1, len(s.t) - 1)
    gap = s.t[nxt] - s.t[nxt - 1] > MAX_TELEMETRY_GAP_S
    idx = np.searchsorted(s.mode_t, t, side="right") - 1
    offboard = np.where(idx >= 0, s.mode_offboard[np.clip(idx, 0, None)], False)
    sp_sorted = np.sort(s.sp_t)
    last = np.searchsorted(sp_sorted, t, side="right") - 1
    age = np.where(last >= 0, t - sp_sorted[np.clip(last, 0, None)], np.inf)
    airborne = height >= MIN_HEIGHT_M
    after_liftoff = np.zeros(len(t), bool)
    for k in np.flatnonzero(airborne & ~np.r_[False, airborne[:-1]]):
        after_liftoff |= (t >= t[k]) & (t < t[k] + TAKEOFF_SKIP_S)
    valid = offboard & (age <= MAX_SETPOINT_AGE_S) & airborne & ~after_liftoff & ~gap
    edges = np.flatnonzero(np.diff(np.r_[0, valid.astype(int), 0]))
    segments = [Segment(t[a:b], v[a:b], inp) for a, b in zip(edges[::2], edges[1::2],
                                                              strict=True) if b - a >= 2]
    if not segments:
        raise IdentifyDataError(f"{source}: no usable samples: the vehicle never flew "
                                "velocity setpoints in OFFBOARD/GUIDED above "
                                f"{MIN_HEIGHT_M} m")
    return FlightData(source, segments, len(s.sp_t), dt)
