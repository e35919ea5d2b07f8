"""Flight data for identification: the commands a vehicle was sent and the body velocities it
reported, read from any .tlog (this station's, MAVProxy's, QGroundControl's, a MAVSDK script's).

Input: SET_POSITION_TARGET_LOCAL_NED addressed to the vehicle, velocity + yaw-rate type mask
1479 (0x05C7), frame MAV_FRAME_BODY_NED (8, heading-rotated body: forward, right, down, CW yaw
rate) or MAV_FRAME_LOCAL_NED (1, world NED velocity). Other masks/frames make the input
unknown until the next supported setpoint. Output: LOCAL_POSITION_NED velocity and ATTITUDE
yaw/yawspeed of the vehicle, converted by ``controller.frames`` to body FLU velocities rotated
by yaw and the CCW yaw rate, i.e. v_b of the paper's model (x, y, z, yaw = forward, left, up,
yaw rate; m/s and rad/s).

Time is the vehicle's (``time_boot_ms``): a setpoint's vehicle time is its own
``time_boot_ms`` in a lockstep flight (the tlog holds the station's grants), else the tlog's
wall-clock stamp mapped through the LOCAL_POSITION_NED records' (wall stamp, time_boot_ms)
pairs, so a vehicle simulated faster than real time (``--speed K``) is handled and link
latency shows up as part of the fitted delay, as it does for the controller.

Samples count only while the vehicle tracks offboard setpoints: PX4 in OFFBOARD (custom main
mode 6) or ArduPilot Copter in GUIDED (custom mode 4), the last setpoint younger than
:data:`MAX_SETPOINT_AGE_S`, above :data:`MIN_HEIGHT_M` (ground contact is not the model)
and not in the first :data:`TAKEOFF_SKIP_S` after lifting off (PX4 ramps the climb command
over MPC_TKO_RAMP_T).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller import frames

MASK_VEL_YAWRATE = 0x05C7
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8
#: A sample is used only if the last setpoint is at most this old (vehicle s).
MAX_SETPOINT_AGE_S = 0.5
#: ... and the vehicle is at least this high above its home (m): no ground contact.
MIN_HEIGHT_M = 0.3
#: ... and not within this long after lifting off (PX4's take-off ramp, MPC_TKO_RAMP_T) (s).
TAKEOFF_SKIP_S = 3.0
#: A longer gap between LOCAL_POSITION_NED samples (vehicle s) breaks a segment.
MAX_TELEMETRY_GAP_S = 0.1
#: Resampling period of the identification grid (s).
GRID_DT = 0.02
AUTOPILOT_PX4, AUTOPILOT_ARDUPILOT = 12, 3


class IdentifyDataError(ValueError):
    """A tlog cannot be read or holds nothing to identify from (message names the file)."""


@dataclass
class InputSignal:
    """Piecewise-constant body command u(t) (4,): ``u[i]`` holds from ``t[i]`` (vehicle s) to
    ``t[i+1]``; a NaN row means the input is unknown there; before ``t[0]`` it is unknown."""

    t: np.ndarray
    u: np.ndarray

    def __post_init__(self) -> None:
        order = np.argsort(self.t, kind="stable")
        self.t = np.asarray(self.t, float)[order]
        self.u = np.asarray(self.u, float).reshape(-1, 4)[order]
        known = np.all(np.isfinite(self.u), axis=1)
        seg = np.diff(self.t, append=self.t[-1] if len(self.t) else 0.0)
        u0 = np.where(known[:, None], self.u, 0.0)
        self._cum = np.concatenate([[np.zeros(4)], np.cumsum(u0 * seg[:, None], axis=0)])[:-1]
        self._cum_unknown = np.concatenate([[0.0], np.cumsum(np.where(known, 0.0, seg))])[:-1]
        self._u0 = u0

    def _integral(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(integral of u from t[0] to t (n,4), unknown time in it (n,)); t < t[0]: -inf."""
        t = np.asarray(t, float)
        i = np.searchsorted(self.t, t, side="right") - 1
        ok = i >= 0
        ic = np.clip(i, 0, None)
        dt = np.where(ok, t - self.t[ic], 0.0)
        known_row = np.all(np.isfinite(self.u[ic]), axis=1)
        integ = self._cum[ic] + self._u0[ic] * dt[:, None]
        unk = self._cum_unknown[ic] + np.where(known_row, 0.0, dt)
        unk = np.where(ok, unk, np.inf)
        return integ, unk

    def mean(self, t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
        """Mean of u over each [t0, t1] (n,4); NaN where any part of it is unknown."""
        i0, k0 = self._integral(t0)
        i1, k1 = self._integral(t1)
        width = (np.asarray(t1, float) - np.asarray(t0, float))[:, None]
        out = (i1 - i0) / width
        fin = np.isfinite(k0) & np.isfinite(k1)
        bad = ~fin | (np.where(fin, k1 - np.where(fin, k0, 0.0), 0.0) > 1e-9)
        out[bad] = np.nan
        return out

    def known(self, t0: np.ndarray, t1: np.ndarray) -> np.ndarray:
        """True where u is known on all of [t0, t1]."""
        _, k0 = self._integral(t0)
        _, k1 = self._integral(t1)
        fin = np.isfinite(k0) & np.isfinite(k1)
        return fin & (np.where(fin, k1 - np.where(fin, k0, 0.0), 0.0) <= 1e-9)


@dataclass
class Segment:
    """Contiguous usable samples: uniform vehicle-time grid ``t`` (s), measured body FLU
    velocities + CCW yaw rate ``v`` (n, 4), and the input that drove them."""

    t: np.ndarray
    v: np.ndarray
    inp: InputSignal


@dataclass
class FlightData:
    """Everything usable from one tlog."""

    source: str
    segments: list[Segment]
    n_setpoints: int
    dt: float = GRID_DT
    #: what the reader skipped (damaged bytes of an onboard log), one line each
    notes: tuple[str, ...] = ()

    @property
    def duration_s(self) -> float:
        return float(sum(s.t[-1] - s.t[0] for s in self.segments if len(s.t) > 1))


def find_tlog(path: Path) -> Path:
    """A run directory -> its ``telemetry.tlog``; a file is returned as is."""
    if path.is_dir():
        cand = path / "telemetry.tlog"
        if cand.is_file():
            return cand
        tl = sorted(path.glob("*.tlog"))
        if len(tl) == 1:
            return tl[0]
        raise IdentifyDataError(f"{path}: no telemetry.tlog in this directory")
    if not path.is_file():
        raise IdentifyDataError(f"{path}: no such file or directory")
    return path


def _offboard(autopilot: int, custom_mode: int) -> bool:
    if autopilot == AUTOPILOT_PX4:
        return (custom_mode >> 16) & 0xFF == 6
    if autopilot == AUTOPILOT_ARDUPILOT:
        return custom_mode == 4
    return False


@dataclass
class _Tlog:
    """What :func:`read_flight` takes from a tlog: LOCAL_POSITION_NED rows (wall s, boot s,
    x, y, z, vx, vy, vz; NED, sorted by boot time, one per stamp), ATTITUDE rows (boot s, yaw,
    yawspeed; NED, the same), the vehicle's modes (wall s, offboard), the setpoints sent to it
    (wall s, frame, type_mask, target_system, (vx, vy, vz, yaw_rate)) and their own boot
    times, and whether the station granted the vehicle's time (lockstep)."""

    lpn: np.ndarray
    att: np.ndarray
    modes: list[tuple[float, bool]]
    sps: list[tuple[float, int, int, int, tuple[float, float, float, float]]]
    sp_boot: list[float]
    lockstep: bool


def read_flight(path: Path, dt: float = GRID_DT) -> FlightData:
    """Read one tlog (or run directory) into :class:`FlightData`; raises IdentifyDataError."""
    tlog = find_tlog(path)
    raw = _read_tlog(tlog)
    clock = _VehicleClock(raw.lpn, raw.att)
    # in lockstep a setpoint carries the vehicle time it was computed at, and the vehicle
    # applies it there (the world waits for it); the wall stamps say nothing about that
    sp_t = (np.array(raw.sp_boot) if raw.lockstep
            else clock.to_vehicle(np.array([s[0] for s in raw.sps])))
    grid_lo, grid_hi = raw.lpn[0, 1], raw.lpn[-1, 1]
    inp = _input_signal(raw, clock, sp_t, dt, grid_hi)
    # the uniform grid and its validity
    t = np.arange(math.ceil(grid_lo / dt) * dt, grid_hi, dt)
    if len(t) < 2:
        raise IdentifyDataError(f"{tlog}: telemetry spans less than {dt} s")
    v = _body_velocities(raw, clock, t)
    valid = _usable(raw, clock, sp_t, t)
    return FlightData(str(tlog), _segments(t, v, valid, inp), len(raw.sps), dt)


def _read_tlog(tlog: Path) -> _Tlog:
    """The vehicle's telemetry and the setpoints sent to it (the vehicle: the first PX4 or
    ArduPilot HEARTBEAT that is not a GCS); IdentifyDataError when unreadable or too thin."""
    os.environ.setdefault("MAVLINK20", "1")
    # lazy: mavutil (~0.5 s, its default dialect) only to read a tlog (not for a ULog or a
    # DataFlash log)
    from pymavlink import mavutil

    try:
        conn = mavutil.mavlink_connection(str(tlog), dialect="common", robust_parsing=True)
    except Exception as exc:  # pymavlink raises assorted errors on unreadable files
        raise IdentifyDataError(f"{tlog}: cannot open as a tlog: {exc}") from None
    lpn: list[tuple[float, ...]] = []  # (wall, boot s, x, y, z, vx, vy, vz) NED
    att: list[tuple[float, float, float]] = []  # (boot s, yaw, yawspeed) NED
    modes: list[tuple[float, bool]] = []  # (wall, offboard)
    # (wall, frame, type_mask, target_system, (vx, vy, vz, yaw_rate))
    sps: list[tuple[float, int, int, int, tuple[float, float, float, float]]] = []
    sp_boot: list[float] = []  # each setpoint's own time_boot_ms (s): vehicle time in lockstep
    lockstep = False  # the station granted the vehicle's time (docs/lockstep.md)
    vehicle: int | None = None
    try:
        while True:
            m = conn.recv_match(
                type=["LOCAL_POSITION_NED", "ATTITUDE", "HEARTBEAT",
                      "SET_POSITION_TARGET_LOCAL_NED", "NAMED_VALUE_INT"])
            if m is None:
                break
            ts = float(getattr(m, "_timestamp", 0.0))
            src = m.get_srcSystem()
            kind = m.get_type()
            if kind == "HEARTBEAT":
                if m.autopilot in (AUTOPILOT_PX4, AUTOPILOT_ARDUPILOT) and m.type != 6:
                    if vehicle is None:
                        vehicle = src
                    if src == vehicle:
                        modes.append((ts, _offboard(m.autopilot, m.custom_mode)))
            elif kind == "LOCAL_POSITION_NED" and (vehicle is None or src == vehicle):
                lpn.append((ts, m.time_boot_ms / 1000.0, m.x, m.y, m.z, m.vx, m.vy, m.vz))
            elif kind == "ATTITUDE" and (vehicle is None or src == vehicle):
                att.append((m.time_boot_ms / 1000.0, m.yaw, m.yawspeed))
            elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                sps.append((ts, int(m.coordinate_frame), int(m.type_mask), int(m.target_system),
                            (float(m.vx), float(m.vy), float(m.vz), float(m.yaw_rate))))
                sp_boot.append(m.time_boot_ms / 1000.0)
            elif kind == "NAMED_VALUE_INT" and str(m.name).rstrip("\x00") in (
                "LOCKSTEP", "LOCKSTEP_P"
            ) and src != vehicle:
                lockstep = True
    except Exception as exc:
        raise IdentifyDataError(f"{tlog}: unreadable tlog: {exc}") from None
    finally:
        conn.close()
    if len(lpn) < 10 or len(att) < 10:
        raise IdentifyDataError(f"{tlog}: too little LOCAL_POSITION_NED/ATTITUDE telemetry "
                                f"({len(lpn)}/{len(att)} messages)")
    if vehicle is not None:
        keep = [k for k, s in enumerate(sps) if s[3] in (vehicle, 0)]
        sps, sp_boot = [sps[k] for k in keep], [sp_boot[k] for k in keep]
    if not sps:
        raise IdentifyDataError(f"{tlog}: no SET_POSITION_TARGET_LOCAL_NED setpoints sent to "
                                "the vehicle: nothing to identify from")
    return _Tlog(_by_first_column_unique(np.array(lpn, float), 1),
                 _by_first_column_unique(np.array(att, float), 0), modes, sps, sp_boot, lockstep)


def _by_first_column_unique(rows: np.ndarray, col: int) -> np.ndarray:
    """``rows`` sorted (stably) by column ``col``, the first row of each value kept."""
    rows = rows[np.argsort(rows[:, col], kind="stable")]
    _, uniq = np.unique(rows[:, col], return_index=True)
    return rows[uniq]


class _VehicleClock:
    """Wall time -> vehicle time through the telemetry's (wall stamp, time_boot) pairs, and
    the vehicle's (unwrapped NED) yaw at a vehicle time."""

    def __init__(self, lpn: np.ndarray, att: np.ndarray) -> None:
        by_wall = lpn[np.argsort(lpn[:, 0], kind="stable")]
        self.wall, self.boot = by_wall[:, 0], np.maximum.accumulate(by_wall[:, 1])
        self.att = att
        self.yaw_unwrapped = np.unwrap(att[:, 1])

    def to_vehicle(self, ts: np.ndarray) -> np.ndarray:
        wall, boot = self.wall, self.boot
        tv = np.interp(ts, wall, boot)
        # outside the telemetry: extrapolate at the median rate
        rate = np.median(np.diff(boot) / np.maximum(np.diff(wall), 1e-6)) if len(wall) > 2 else 1
        tv = np.where(ts < wall[0], boot[0] - (wall[0] - ts) * rate, tv)
        return np.where(ts > wall[-1], boot[-1] + (ts - wall[-1]) * rate, tv)

    def yaw_at(self, tv: np.ndarray) -> np.ndarray:
        return np.interp(tv, self.att[:, 0], self.yaw_unwrapped)


def _input_signal(raw: _Tlog, clock: _VehicleClock, sp_t: np.ndarray, dt: float,
                  grid_hi: float) -> InputSignal:
    """The input events (vehicle time ``sp_t``, body FLU command; NaN = an unsupported
    setpoint); a LOCAL_NED world velocity is turned into body commands every ``dt`` with the
    vehicle's yaw, up to the next setpoint (the last: up to ``grid_hi``)."""
    events_t: list[float] = []
    events_u: list[np.ndarray] = []
    nan4 = np.full(4, np.nan)
    sps = raw.sps
    for k, (_, frame, mask, _, vals) in enumerate(sps):
        t_k = float(sp_t[k])
        if mask != MASK_VEL_YAWRATE or frame not in (MAV_FRAME_BODY_NED, MAV_FRAME_LOCAL_NED) \
                or not all(math.isfinite(v) for v in vals):
            events_t.append(t_k)
            events_u.append(nan4)
            continue
        if frame == MAV_FRAME_BODY_NED:
            events_t.append(t_k)
            events_u.append(frames.body_ned_setpoint_to_command(*vals))
            continue
        # LOCAL_NED: a world velocity; its body command turns with the vehicle's yaw
        t_end = float(sp_t[k + 1]) if k + 1 < len(sps) else grid_hi
        ts_local = np.concatenate([[t_k], np.arange(math.ceil(t_k / dt) * dt, t_end, dt)])
        for tl in ts_local:
            psi = frames.yaw_ned_to_enu(float(clock.yaw_at(np.array([tl]))[0]))
            events_t.append(float(tl))
            events_u.append(frames.local_ned_velocity_to_command(
                np.array(vals[:3]), vals[3], psi))
    return InputSignal(np.array(events_t), np.array(events_u))


def _body_velocities(raw: _Tlog, clock: _VehicleClock, t: np.ndarray) -> np.ndarray:
    """The measured body FLU velocities and CCW yaw rate (n, 4) on the grid ``t``."""
    L, A = raw.lpn, raw.att
    vel_ned = np.column_stack([np.interp(t, L[:, 1], L[:, c]) for c in (5, 6, 7)])
    yaw_ned = clock.yaw_at(t)
    yawspeed = np.interp(t, A[:, 0], A[:, 2])
    v = np.empty((len(t), 4))
    for n in range(len(t)):
        x = frames.state_from_ned(np.zeros(3), vel_ned[n], float(yaw_ned[n]), float(yawspeed[n]))
        v[n] = x[4:8]
    return v


def _usable(raw: _Tlog, clock: _VehicleClock, sp_t: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Where on the grid ``t`` a sample counts: offboard, a fresh setpoint, airborne, not
    just after lift-off, no telemetry gap (see the module docstring)."""
    L = raw.lpn
    height = -np.interp(t, L[:, 1], L[:, 4])
    # gaps in the telemetry break the data
    nxt = np.clip(np.searchsorted(L[:, 1], t), 1, len(L) - 1)
    gap = L[nxt, 1] - L[nxt - 1, 1] > MAX_TELEMETRY_GAP_S
    if raw.modes:
        mw = np.array([m[0] for m in raw.modes])
        mo = np.array([m[1] for m in raw.modes], bool)
        idx = np.searchsorted(clock.to_vehicle(mw), t, side="right") - 1
        offboard = np.where(idx >= 0, mo[np.clip(idx, 0, None)], False)
    else:  # no vehicle heartbeat recorded: trust the setpoints alone
        offboard = np.ones(len(t), bool)
    last_sp = np.searchsorted(np.sort(sp_t), t, side="right") - 1
    age = np.where(last_sp >= 0, t - np.sort(sp_t)[np.clip(last_sp, 0, None)], np.inf)
    # lift-off: PX4 ramps the climb command over MPC_TKO_RAMP_T (3 s) after leaving the ground
    airborne = height >= MIN_HEIGHT_M
    lift = np.flatnonzero(airborne & ~np.r_[False, airborne[:-1]])
    after_liftoff = np.zeros(len(t), bool)
    for k in lift:
        after_liftoff |= (t >= t[k]) & (t < t[k] + TAKEOFF_SKIP_S)
    return offboard & (age <= MAX_SETPOINT_AGE_S) & airborne & ~after_liftoff & ~gap


def _segments(t: np.ndarray, v: np.ndarray, valid: np.ndarray,
              inp: InputSignal) -> list[Segment]:
    """The runs of at least two valid samples."""
    segments: list[Segment] = []
    n = 0
    while n < len(t):
        if not valid[n]:
            n += 1
            continue
        m = n
        while m < len(t) and valid[m]:
            m += 1
        if m - n >= 2:
            segments.append(Segment(t[n:m], v[n:m], inp))
        n = m
    return segments
