"""Identification data from the autopilot's own flight logs, recognised by content (not by
file name): PX4 ULog (``.ulg``, read with pyulog) and ArduPilot DataFlash (``.bin``, read
with pymavlink's DFReader); anything else is read as a tlog (:mod:`gcs.identify.data`).

What is read (units as logged; converted by ``controller.frames`` to the paper's body FLU
velocity and CCW yaw rate, as the tlog reader does):

- ULog: ``trajectory_setpoint`` (the setpoint PX4 flew: world NED velocity m/s, yawspeed
  rad/s CW; a row without a finite velocity is a position setpoint: input unknown) merged
  with ``vehicle_local_position_setpoint`` (the same velocity, logged twice as often:
  :func:`_ulog_setpoints`),
  ``vehicle_local_position`` (NED z m, vx/vy/vz m/s), ``vehicle_attitude`` (quaternion ->
  yaw), ``vehicle_angular_velocity`` (body z rate rad/s; without it the yaw's derivative),
  ``vehicle_status`` (nav_state 14 = OFFBOARD; vehicle_type 2 = fixed wing: refused).
- DataFlash: ``GUIP`` (the guided target; Type 4 = velocity, vX/vY/vZ NEU m/s, as
  ArduCopter logs its cm/s target times 0.01), ``XKF1``
  (EKF core 0: VN/VE/VD m/s, PD m, Yaw deg), ``RATE`` (Y the measured yaw rate deg/s),
  ``ATT`` (DesYaw deg: its rate is the yaw input, as GUIP carries none:
  :func:`_dataflash_inputs`), ``MODE`` (ModeNum 4 = GUIDED); an
  ``MSG`` naming ArduPlane, Rover or Sub: refused.

Samples count under the tlog reader's rules (offboard/GUIDED, a setpoint at most
``MAX_SETPOINT_AGE_S`` old, above ``MIN_HEIGHT_M`` from where the log starts, not in the first
``TAKEOFF_SKIP_S`` after lift-off). A log without a needed topic or message is refused naming
it and how long each was found; a truncated log is used up to where it stops.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import io
import math
import os
import sys
import tempfile
from collections.abc import Iterator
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
    n_setpoints: int = -1  # the setpoints logged (GUIP, trajectory_setpoint); -1: len(sp_t)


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
    from pyulog import ULog  # lazy: pyulog only to read a ULog (tlogs and DataFlash need none)

    src = str(path)
    try:
        with _captured_output():  # pyulog prints its warnings
            ulog = ULog(src, ["trajectory_setpoint", "vehicle_local_position",
                              "vehicle_attitude", "vehicle_angular_velocity", "vehicle_status",
                              "vehicle_local_position_setpoint"])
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
    sp_t, sp_vel, sp_rate = _ulog_setpoints(times("trajectory_setpoint"), sp,
                                            times("vehicle_local_position_setpoint"),
                                            topics.get("vehicle_local_position_setpoint"))
    series = _Series(
        times("vehicle_local_position"),
        np.column_stack([lp["vx"], lp["vy"], lp["vz"]]).astype(float),
        np.asarray(lp["z"], float), t_att, yaw, yawspeed, sp_t, sp_vel, sp_rate,
        times("vehicle_status"), np.asarray(st["nav_state"]) == PX4_NAV_OFFBOARD,
        len(times("trajectory_setpoint")))
    fd = _build(src, series, dt)
    if ulog.file_corruption:
        fd = dataclasses.replace(fd, notes=(f"{src}: damaged data skipped (pyulog found the "
                                            "file corrupt and resynchronised)",))
    return fd


def _ulog_setpoints(t_ts: np.ndarray, ts: dict, t_lps: np.ndarray, lps: dict | None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The velocity setpoint PX4 flew, as its logger sampled it: (times s, world NED
    velocity (k, 3) m/s, yawspeed rad/s CW), NaN where it was not a velocity setpoint.

    PX4's logger keeps ``trajectory_setpoint`` at 5 Hz (200 ms interval) and
    ``vehicle_local_position_setpoint`` at 10 Hz (``logged_topics.cpp``), whatever the rate
    the station sent; the second carries the same velocity and yawspeed once the position
    controller took it. Both are merged in time order; a ``vehicle_local_position_setpoint``
    sample counts only while the last ``trajectory_setpoint`` is a pure velocity setpoint
    (finite velocity, no position): otherwise its velocity is the controller's output."""
    vel = np.column_stack([ts[f"velocity[{i}]"] for i in range(3)]).astype(float)
    rate = np.asarray(ts["yawspeed"], float)
    if lps is None or len(t_lps) < 10 or not len(t_ts):
        return t_ts, vel, rate
    pos = np.column_stack([ts[f"position[{i}]"] for i in range(3)]).astype(float)
    pure = np.all(np.isfinite(vel), axis=1) & ~np.any(np.isfinite(pos), axis=1)
    last = np.searchsorted(t_ts, t_lps, side="right") - 1
    use = (last >= 0) & pure[np.clip(last, 0, None)]
    l_vel = np.column_stack([lps[c] for c in ("vx", "vy", "vz")]).astype(float)[use]
    t = np.concatenate([t_ts, t_lps[use]])
    order = np.argsort(t, kind="stable")
    return (t[order], np.concatenate([vel, l_vel])[order],
            np.concatenate([rate, np.asarray(lps["yawspeed"], float)[use]])[order])


@contextlib.contextmanager
def _captured_output() -> Iterator[io.StringIO]:
    """Everything written to stdout and stderr inside, at the file-descriptor level too
    (pymavlink's compiled DataFlash indexer prints "bad header" per damaged byte from C), in
    the yielded buffer once the block ends; the terminal sees none of it."""
    out = io.StringIO()
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # no descriptors 1 and 2 (a daemon): nothing reaches a terminal anyway
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            yield out
        return
    with tempfile.TemporaryFile() as tmp:
        try:
            os.dup2(tmp.fileno(), 1)
            os.dup2(tmp.fileno(), 2)
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
                yield out
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            tmp.seek(0)
            out.write(tmp.read().decode("utf-8", "replace"))


def _dataflash_messages(path: Path) -> tuple[dict[str, list[dict]], int]:
    """The messages identification reads (EKF core 0 only), and how many damaged bytes
    DFReader skipped (it says "bad header" for each on stderr; kept from the terminal)."""
    os.environ.setdefault("MAVLINK20", "1")
    # lazy: DFReader loads mavutil (~0.7 s) only to read a DataFlash log
    from pymavlink import DFReader

    out: dict[str, list[dict]] = {k: [] for k in ("XKF1", "RATE", "ATT", "GUIP", "MODE",
                                                  "MSG")}
    try:
        with _captured_output() as chatter:
            r = DFReader.DFReader_binary(str(path))
            while (m := r.recv_match(type=list(out))) is not None:
                d = m.to_dict()
                if m.get_type() == "XKF1" and int(d.get("C", 0)) != 0:
                    continue
                out[m.get_type()].append(d)
    except Exception as exc:  # DFReader raises assorted errors on damaged files
        raise IdentifyDataError(f"{path}: not a readable DataFlash log: {exc}") from None
    return out, chatter.getvalue().count("bad header")


def read_dataflash(path: Path, dt: float = GRID_DT) -> FlightData:
    """An ArduPilot DataFlash log -> FlightData (module docstring); IdentifyDataError."""
    src = str(path)
    msgs, damaged = _dataflash_messages(path)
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
    g = msgs["GUIP"]
    sp_t = times("GUIP")
    vel = np.array([[d["vX"], d["vY"], -d["vZ"]]
                    if int(d["Type"]) == GUIP_VELOCITY else [math.nan] * 3 for d in g], float)
    t_x = times("XKF1")
    ev_t, ev_vel, ev_rate = _dataflash_inputs(msgs, sp_t, vel)
    series = _Series(
        t_x, np.column_stack([k["VN"], k["VE"], k["VD"]]), k["PD"], t_x,
        np.unwrap(np.radians(k["Yaw"])), np.interp(t_x, t_rate, rate_y), ev_t, ev_vel,
        ev_rate, times("MODE"),
        np.array([int(d["ModeNum"]) == COPTER_GUIDED for d in msgs["MODE"]]), len(sp_t))
    fd = _build(src, series, dt)
    if damaged:
        fd = dataclasses.replace(fd, notes=(f"{src}: {damaged} damaged byte(s) skipped",))
    return fd


def _dataflash_inputs(msgs: dict[str, list[dict]], sp_t: np.ndarray, vel: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(event times s, world NED velocity (k, 3) m/s, yaw rate rad/s CW): the guided
    target's velocity held from each GUIP, and the yaw-rate command. GUIP carries no yaw
    rate; the rate of the attitude target's heading (``ATT.DesYaw``, deg) is what ArduCopter
    made of the one sent (after its ATC_ACCEL_Y_MAX shaping: 0.97 of the sent rate on
    ArduCopter SITL, docs/vehicle-files.md), held over each interval between ATT samples
    (its mean there). ``RATE.YDes`` is not: the rate controller's target adds the heading
    error's correction (1.31 of the sent rate there); it is used only in a log without ATT,
    sampled at each GUIP."""
    att = msgs["ATT"]
    if len(att) < 10:
        t_rate = np.array([d["TimeUS"] for d in msgs["RATE"]], float) / 1e6
        ydes = np.radians([d["YDes"] for d in msgs["RATE"]])
        return sp_t, vel, np.interp(sp_t, t_rate, ydes)
    t_a = np.array([d["TimeUS"] for d in att], float) / 1e6
    des = np.unwrap(np.radians([d["DesYaw"] for d in att]))
    step = np.diff(t_a)
    rate = np.diff(des) / np.where(step > 0, step, np.inf)
    ev = np.union1d(sp_t, t_a[:-1])
    g = np.searchsorted(sp_t, ev, side="right") - 1
    a = np.searchsorted(t_a, ev, side="right") - 1
    vel_ev = np.where((g >= 0)[:, None], vel[np.clip(g, 0, None)], np.nan)
    ok = (a >= 0) & (a < len(rate))
    return ev, vel_ev, np.where(ok, rate[np.clip(a, 0, len(rate) - 1)], np.nan)


def _max_gap(t: np.ndarray) -> float:
    """The longest step between state samples that does not break a segment (s): the tlog
    rule's :data:`MAX_TELEMETRY_GAP_S`, or 2.5 of the log's own median step if it samples
    slower (ArduCopter logs XKF1 at 10 Hz, PX4 hardware vehicle_local_position at 10 Hz)."""
    step = float(np.median(np.diff(t))) if len(t) > 2 else 0.0
    return max(MAX_TELEMETRY_GAP_S, 2.5 * step)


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
    gap = s.t[nxt] - s.t[nxt - 1] > _max_gap(s.t)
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
    return FlightData(source, segments, s.n_setpoints if s.n_setpoints >= 0 else len(s.sp_t),
                      dt)
