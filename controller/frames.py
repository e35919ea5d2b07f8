"""The one place where frames are converted: paper/mission frame <-> MAVLink frames.

Paper/mission frame: world ENU (x east, y north, z up, yaw psi CCW from +x, rad), body FLU
rotated by yaw only. MAVLink: LOCAL_NED (x north, y east, z down, yaw CW from north) and body
FRD (forward, right, down; BODY_NED setpoints are rotated by heading only, as PX4 does).
"""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle (rad) to (-pi, pi]."""
    if np.ndim(a) == 0:  # scalar fast path (called at every physics step of the mock)
        w = math.fmod(float(a) + math.pi, 2.0 * math.pi)
        if w < 0.0:
            w += 2.0 * math.pi
        w -= math.pi
        return math.pi if w <= -math.pi else w
    w = np.mod(np.asarray(a, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def enu_to_ned(p_enu: np.ndarray) -> np.ndarray:
    """World vector ENU -> NED (positions or velocities, m or m/s)."""
    p = np.asarray(p_enu, dtype=float)
    return np.array([p[1], p[0], -p[2]])


def ned_to_enu(p_ned: np.ndarray) -> np.ndarray:
    """World vector NED -> ENU (positions or velocities, m or m/s)."""
    p = np.asarray(p_ned, dtype=float)
    return np.array([p[1], p[0], -p[2]])


def yaw_enu_to_ned(psi_enu: float) -> float:
    """Yaw CCW-from-east (rad) -> yaw CW-from-north (rad), wrapped to (-pi, pi]."""
    return wrap_angle(math.pi / 2.0 - psi_enu)


def yaw_ned_to_enu(psi_ned: float) -> float:
    """Yaw CW-from-north (rad) -> yaw CCW-from-east (rad), wrapped to (-pi, pi]."""
    return wrap_angle(math.pi / 2.0 - psi_ned)


def body_flu_to_frd(u_flu: np.ndarray) -> np.ndarray:
    """Body command/velocity [fwd, left, up, yawrate CCW] -> [fwd, right, down, yawrate CW]."""
    u = np.asarray(u_flu, dtype=float)
    return np.array([u[0], -u[1], -u[2], -u[3]])


def body_frd_to_flu(u_frd: np.ndarray) -> np.ndarray:
    """Body [fwd, right, down, yawrate CW] -> [fwd, left, up, yawrate CCW]."""
    return body_flu_to_frd(u_frd)  # the map is an involution


def world_to_body_enu(v_enu: np.ndarray, psi_enu: float) -> np.ndarray:
    """World ENU horizontal+vertical velocity (3,) -> body FLU (3,), rotated by yaw only."""
    v = np.asarray(v_enu, dtype=float)
    c, s = math.cos(psi_enu), math.sin(psi_enu)
    return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])


def body_to_world_enu(v_flu: np.ndarray, psi_enu: float) -> np.ndarray:
    """Body FLU (3,) -> world ENU (3,), rotated by yaw only."""
    v = np.asarray(v_flu, dtype=float)
    c, s = math.cos(psi_enu), math.sin(psi_enu)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def state_from_ned(
    pos_ned: np.ndarray, vel_ned: np.ndarray, yaw_ned: float, yawrate_ned: float
) -> np.ndarray:
    """Paper state x = [x, y, z, psi, u, v, w, r] (ENU/FLU) from NED telemetry
    (LOCAL_POSITION_NED position m and velocity m/s, ATTITUDE yaw rad and yawspeed rad/s)."""
    p_enu = ned_to_enu(pos_ned)
    psi = yaw_ned_to_enu(yaw_ned)
    v_b = world_to_body_enu(ned_to_enu(vel_ned), psi)
    return np.array([p_enu[0], p_enu[1], p_enu[2], psi, v_b[0], v_b[1], v_b[2], -yawrate_ned])


def state_to_ned(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Inverse of :func:`state_from_ned`: (pos_ned, vel_ned, yaw_ned, yawrate_ned)."""
    x = np.asarray(x, dtype=float)
    v_enu = body_to_world_enu(x[4:7], x[3])
    return enu_to_ned(x[0:3]), enu_to_ned(v_enu), yaw_enu_to_ned(x[3]), -float(x[7])


def command_to_body_ned_setpoint(u_flu: np.ndarray) -> tuple[float, float, float, float]:
    """NMPC input [u_x fwd, u_y left, u_z up, u_psi CCW] -> SET_POSITION_TARGET_LOCAL_NED in
    MAV_FRAME_BODY_NED: (vx fwd m/s, vy right m/s, vz down m/s, yaw_rate CW rad/s)."""
    vx, vy, vz, yr = body_flu_to_frd(u_flu)
    return float(vx), float(vy), float(vz), float(yr)


def body_ned_setpoint_to_command(vx: float, vy: float, vz: float, yaw_rate: float) -> np.ndarray:
    """Inverse of :func:`command_to_body_ned_setpoint`: the paper-frame input u (4,)."""
    return body_frd_to_flu(np.array([vx, vy, vz, yaw_rate]))


def local_ned_velocity_to_command(
    v_ned: np.ndarray, yaw_rate_ned: float, psi_enu: float
) -> np.ndarray:
    """A MAV_FRAME_LOCAL_NED velocity setpoint -> body FLU command at heading ``psi_enu``."""
    v_b = world_to_body_enu(ned_to_enu(v_ned), psi_enu)
    return np.array([v_b[0], v_b[1], v_b[2], -yaw_rate_ned])
