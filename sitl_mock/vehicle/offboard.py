"""Offboard setpoints: SET_POSITION_TARGET_LOCAL_NED as PX4 takes it (frames, type_mask,
non-finite values), the u_max monitor of accepted setpoints (over-limit velocity axes clamped,
counted, reported) and the setpoint's freshness (PX4's offboard availability, COM_OF_LOSS_T).

Values arrive NED/FRD (m, m/s, rad, rad/s) and are turned into the plant's body FLU command only
via ``controller.frames``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from controller import frames
from controller.model import NU

from .codes import MAV_FRAME_BODY_NED, MAV_FRAME_LOCAL_NED, SEV_WARNING


@dataclass
class Setpoint:
    """An accepted SET_POSITION_TARGET_LOCAL_NED, reduced to what the vehicle tracks.

    ``kind`` 'vel' or 'pos'; frame 1 (LOCAL_NED) or 8 (BODY_NED); NED/FRD values as sent
    (m, m/s, rad, rad/s); yaw/yaw_rate None when ignored by the type_mask.
    """

    t: float
    frame: int
    kind: str
    pos_ned: np.ndarray | None
    vel: np.ndarray | None  # NED (frame 1) or body FRD (frame 8), m/s
    yaw: float | None
    yaw_rate: float | None
    u_flu: np.ndarray = field(default_factory=lambda: np.zeros(NU))  # command at arrival, FLU
    clamped: bool = False


def _type_mask_kind(mask: int) -> str | None:
    """'vel', 'pos' or None (unsupported) from a SET_POSITION_TARGET type_mask."""
    pos_bits = mask & 0x7
    vel_bits = (mask >> 3) & 0x7
    acc_bits = (mask >> 6) & 0x7
    if mask & 0x200:  # force setpoint
        return None
    if acc_bits != 0x7:  # accelerations used: not supported
        return None
    if pos_bits == 0x7 and vel_bits == 0:
        return "vel"
    if pos_bits == 0 and vel_bits in (0, 0x7):
        return "pos"
    return None


class OffboardSetpoints:
    """Setpoint handling, mixed into :class:`sitl_mock.vehicle.Vehicle` (reads ``t``, ``x``,
    ``params``, ``u_max``; writes ``setpoint``, ``last_setpoint_t`` and the counters; the
    position setpoint's velocity comes from the mode controller's ``_position_p``)."""

    def setpoint_fresh(self) -> bool:
        """PX4's offboard availability: the last accepted setpoint is at most COM_OF_LOSS_T
        (simulated s) old. PX4's commander checks only this age (offboardCheck.cpp,
        ``data_is_recent``), so one fresh setpoint is enough to enter OFFBOARD (or arm in it);
        the same test, failing, is the offboard-loss failsafe."""
        if self.last_setpoint_t is None:
            return False
        return self.t - self.last_setpoint_t <= max(float(self.params["COM_OF_LOSS_T"]), 0.0)

    def offer_setpoint(
        self,
        frame: int,
        type_mask: int,
        pos: tuple[float, float, float],
        vel: tuple[float, float, float],
        yaw: float,
        yaw_rate: float,
    ) -> tuple[Setpoint | None, str]:
        """SET_POSITION_TARGET_LOCAL_NED. Returns (accepted setpoint, '') or (None, reason).

        Rejected setpoints change nothing (never half-applied). The accepted one is checked
        against the vehicle's u_max (FLU axes): over-limit axes are clamped and counted.
        """
        if frame not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_NED):
            return self._reject("frame", f"Offboard: coordinate frame {frame} unsupported")
        kind = _type_mask_kind(int(type_mask))
        if kind is None:
            return self._reject("type_mask", f"Offboard: type_mask 0x{type_mask:04x} unsupported")
        if kind == "pos" and frame != MAV_FRAME_LOCAL_NED:
            return self._reject("frame", f"Offboard: position in frame {frame} unsupported")
        yaw_used = not (type_mask & 0x400)
        rate_used = not (type_mask & 0x800)
        vel_used = kind == "vel" or ((type_mask >> 3) & 0x7) == 0
        vals: list[float] = []
        if kind == "pos":
            vals += list(pos)
        if vel_used:
            vals += list(vel)
        if yaw_used:
            vals.append(yaw)
        if rate_used:
            vals.append(yaw_rate)
        if not all(math.isfinite(v) for v in vals):
            return self._reject("non_finite", "Offboard: setpoint has NaN/inf fields")
        sp = Setpoint(
            t=self.t,
            frame=frame,
            kind=kind,
            pos_ned=np.array(pos, float) if kind == "pos" else None,
            vel=np.array(vel, float) if vel_used else None,
            yaw=float(yaw) if yaw_used else None,
            yaw_rate=float(yaw_rate) if rate_used and not yaw_used else None,
        )
        return self._accept_setpoint(sp)

    def _accept_setpoint(self, sp: Setpoint) -> tuple[Setpoint, str]:
        """Store a valid setpoint as the current one, after the u_max monitor: the FLU command
        it gives at the current state is checked against :attr:`u_max`; over-limit axes of a
        velocity setpoint are clamped, counted and reported (STATUSTEXT at most once a s)."""
        kind = sp.kind
        u = self._setpoint_command(sp)
        umax = self.u_max
        over = np.abs(u) > umax * (1.0 + 1e-6) + 1e-9
        if kind == "vel" and np.any(over):
            excess = np.abs(u) - umax
            self.counters.umax_violations += 1
            for i in np.flatnonzero(over):
                self.counters.umax_violations_axis[i] += 1
                self.counters.umax_worst_excess[i] = max(
                    self.counters.umax_worst_excess[i], float(excess[i])
                )
            sp.clamped = True
            self._umax_unreported += 1
            if self.t - self._last_umax_report >= 1.0:
                axes = ",".join(("fwd", "left", "up", "yaw")[i] for i in np.flatnonzero(over))
                self.say(
                    SEV_WARNING,
                    f"u_max exceeded ({axes}) x{self._umax_unreported}: clamped",
                )
                self._last_umax_report = self.t
                self._umax_unreported = 0
        sp.u_flu = np.clip(u, -umax, umax) if kind == "vel" else u
        self.setpoint = sp
        self.last_setpoint_t = self.t
        self.counters.setpoints_accepted += 1
        return sp, ""

    def _reject(self, key: str, text: str) -> tuple[None, str]:
        rej = self.counters.setpoints_rejected
        rej[key] = rej.get(key, 0) + 1
        n = self._reject_texts.get(text, 0)  # each distinct reason: said once, then every 100th
        self._reject_texts[text] = n + 1
        if n == 0 or (n + 1) % 100 == 0:
            self.say(SEV_WARNING, text if n == 0 else f"{text} (x{n + 1})")
        return None, text

    def _setpoint_command(self, sp: Setpoint) -> np.ndarray:
        """Body FLU command (4,) for the setpoint at the current state (not clamped)."""
        psi = float(self.x[3])
        if sp.kind == "vel":
            assert sp.vel is not None
            if sp.frame == MAV_FRAME_BODY_NED:
                u = frames.body_ned_setpoint_to_command(
                    sp.vel[0], sp.vel[1], sp.vel[2], sp.yaw_rate or 0.0
                )
            else:
                u = frames.local_ned_velocity_to_command(sp.vel, sp.yaw_rate or 0.0, psi)
        else:
            assert sp.pos_ned is not None
            pos_enu = frames.ned_to_enu(sp.pos_ned)
            v_enu = self._position_p(pos_enu)
            if sp.vel is not None:
                v_enu = v_enu + frames.ned_to_enu(sp.vel)
            u = frames.local_ned_velocity_to_command(
                frames.enu_to_ned(v_enu), sp.yaw_rate or 0.0, psi
            )
        if sp.yaw is not None:
            u = np.array(u, float)
            u[3] = self._yaw_p(frames.yaw_ned_to_enu(sp.yaw))
        return np.asarray(u, float)
