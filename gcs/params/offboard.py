"""The autopilot parameters that decide how offboard flight behaves and fails, checked
against a mission: pure functions of the values read (no I/O).

Each check is one line with a :class:`Verdict`: PASS, WARN (the flight may go ahead) or
REFUSE (arming is refused; the line names the parameter, its value, the limit and the fix).

- Limits: the mission's ``u_max`` (body FLU m/s and rad/s) against the velocity the autopilot
  flies in its external mode. PX4 limits an offboard velocity setpoint by MPC_XY_VEL_MAX
  (horizontal norm) and MPC_Z_VEL_MAX_UP/DN (m/s); ArduCopter GUIDED by WPNAV_SPEED and
  WPNAV_SPEED_UP/DN (cm/s) and its lean by ANGLE_MAX (cdeg). A single axis above the limit
  refuses (the model cannot be flown); only the horizontal norm of two axes above it warns.
  The yaw-rate limits of auto modes (PX4 MPC_YAWRAUTO_MAX deg/s, ArduCopter ATC_SLEW_YAW
  cdeg/s) warn.
- Station loss: how long the vehicle flies a stale setpoint (PX4 COM_OF_LOSS_T, ArduCopter
  GUID_TIMEOUT, s) against :data:`MAX_STALE_S` and the mission's own telemetry timeout, and
  what it does then (PX4 COM_OBL_RC_ACT; ArduCopter hovers in GUIDED, then FS_GCS_ENABLE
  after FS_GCS_TIMEOUT): one line saying what the vehicle will do if the station dies, and
  how soon.
- RC loss in offboard (PX4 COM_RCL_EXCEPT bit 2): unset, an RC-less vehicle failsafes (to
  NAV_RCL_ACT) COM_RC_LOSS_T after entering OFFBOARD.
- The autopilot's own fence: ArduCopter's (FENCE_ENABLE, FENCE_TYPE, FENCE_RADIUS/
  FENCE_ALT_MAX m less FENCE_MARGIN) and PX4's distance limits (GF_MAX_HOR_DIST from home,
  GF_MAX_VER_DIST above home, m; 0 = off). The mission's reference leaving it refuses (the
  vehicle would take over with FENCE_ACTION / GF_ACTION mid-mission); PX4's GF_ACTION 0
  (none) and 1 (warning) only warn.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

#: The longest the station accepts a vehicle flying its last setpoint without the station (s):
#: three times PX4's default COM_OF_LOSS_T (1 s) and ArduCopter's default GUID_TIMEOUT (3 s).
MAX_STALE_S = 3.0
#: standard gravity (m/s^2)
G = 9.80665

PX4_PARAMS = ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_YAWRAUTO_MAX",
              "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RCL_EXCEPT", "COM_RC_LOSS_T",
              "NAV_RCL_ACT", "NAV_DLL_ACT", "COM_DL_LOSS_T", "GF_ACTION", "GF_MAX_HOR_DIST",
              "GF_MAX_VER_DIST")
ARDUPILOT_PARAMS = ("WPNAV_SPEED", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "ANGLE_MAX",
                    "ATC_SLEW_YAW", "GUID_TIMEOUT", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT",
                    "FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION", "FENCE_ALT_MAX",
                    "FENCE_RADIUS", "FENCE_MARGIN")
#: ArduCopter FENCE_TYPE bits
FENCE_ALT_MAX_BIT, FENCE_CIRCLE_BIT = 1, 2
#: ArduCopter FENCE_ACTION
AP_FENCE_ACTIONS = {0: "report only", 1: "RTL or Land", 2: "Land", 3: "SmartRTL or RTL or Land",
                    4: "Brake or Land", 5: "SmartRTL or Land"}

#: PX4 GF_ACTION (navigator/geofence_params.c)
PX4_GF_ACTIONS = {0: "none", 1: "warning", 2: "Hold", 3: "Return", 4: "Terminate", 5: "Land"}

#: PX4 COM_OBL_RC_ACT: what the vehicle does once offboard setpoints stop.
PX4_OBL_ACTIONS = {0: "Position (Hold without RC)", 1: "Altitude", 2: "Manual", 3: "Return",
                   4: "Land", 5: "Hold", 6: "Terminate", 7: "Disarm"}
PX4_RCL_ACTIONS = {1: "Hold", 2: "Return", 3: "Land", 5: "Terminate", 6: "Disarm"}
#: ArduCopter FS_GCS_ENABLE: the GCS-heartbeat failsafe.
AP_GCS_ACTIONS = {0: "off", 1: "RTL", 2: "RTL (continue mission)", 3: "SmartRTL or RTL",
                  4: "SmartRTL or Land", 5: "Land", 6: "Auto DO_LAND_START or RTL", 7: "Brake"}


class Verdict(enum.Enum):
    """One check's outcome."""

    PASS = "pass"
    WARN = "warn"
    REFUSE = "refuse"


class Dialect(enum.Enum):
    """Whose parameters."""

    PX4 = "PX4"
    ARDUPILOT = "ArduPilot"


@dataclass(frozen=True)
class ParamCheck:
    """One line: ``name`` (what is checked), the verdict, the detail."""

    name: str
    verdict: Verdict
    detail: str

    def line(self) -> str:
        return f"{self.verdict.value.upper():<6} {self.name}: {self.detail}"


def needed(dialect: Dialect) -> tuple[str, ...]:
    """The parameter names the checks of ``dialect`` read."""
    return PX4_PARAMS if dialect is Dialect.PX4 else ARDUPILOT_PARAMS


def _missing(name: str, what: str) -> ParamCheck:
    return ParamCheck(what, Verdict.WARN, f"{name} not read (no PARAM_VALUE): not checked")


def _speed(what: str, axes: str, u: np.ndarray, param: str, limit: float,
           unit_scale: float, unit: str) -> ParamCheck:
    """u (m/s, per axis) against one limit (m/s); the parameter in its own unit."""
    shown = f"{param} {limit * unit_scale:g} {unit}"
    worst = float(np.max(u))
    norm = float(np.linalg.norm(u))
    if worst > limit + 1e-9:
        return ParamCheck(what, Verdict.REFUSE,
                          f"u_max {axes} {worst:g} m/s > {shown} ({limit:g} m/s): the vehicle "
                          f"clips the commands the model assumes; lower [vehicle] u_max to "
                          f"<= {limit:g} or set {param} >= {worst * unit_scale:g}")
    if norm > limit + 1e-9:
        return ParamCheck(what, Verdict.WARN,
                          f"u_max {axes} combined {norm:.3g} m/s > {shown}: diagonal commands "
                          f"are clipped to {limit:g} m/s; set {param} >= "
                          f"{math.ceil(norm * unit_scale * 100) / 100:g} to fly them")
    return ParamCheck(what, Verdict.PASS, f"u_max {axes} {norm:.3g} m/s <= {shown}")


def _yaw(u_yaw: float, param: str, value: float | None, scale_deg: float,
         unit: str) -> ParamCheck:
    if value is None:
        return _missing(param, "yaw rate")
    lim = math.radians(value / scale_deg)
    shown = f"{param} {value:g} {unit} ({lim:.3g} rad/s)"
    if u_yaw > lim + 1e-9:
        return ParamCheck("yaw rate", Verdict.WARN,
                          f"u_max yaw {u_yaw:g} rad/s > {shown}: auto modes (Hold, Return "
                          f"after a failsafe) turn slower; set {param} >= "
                          f"{math.degrees(u_yaw) * scale_deg:.0f}")
    return ParamCheck("yaw rate", Verdict.PASS, f"u_max yaw {u_yaw:g} rad/s <= {shown}")


def _stale(param: str, t: float, u_xy: float, telemetry_timeout_s: float,
           then: str) -> ParamCheck:
    """How long a stale setpoint is flown, and what follows (``then``)."""
    blind = f"up to {t * u_xy:.1f} m at u_max"
    if t > MAX_STALE_S:
        return ParamCheck("station loss", Verdict.REFUSE,
                          f"{param} {t:g} s > {MAX_STALE_S:g} s: a dead station leaves the "
                          f"vehicle on its last setpoint for {t:g} s ({blind}); set {param} "
                          f"<= {MAX_STALE_S:g}")
    verdict = Verdict.PASS
    note = ""
    if t < telemetry_timeout_s:
        verdict = Verdict.WARN
        note = (f"; shorter than the station's telemetry timeout {telemetry_timeout_s:g} s: "
                f"a link gap the station rides out ends offboard flight")
    return ParamCheck("station loss", verdict,
                      f"if the station dies the vehicle flies its last setpoint for {t:g} s "
                      f"({param}; {blind}), then {then}{note}")


def _px4(p: Mapping[str, float | None], u: np.ndarray, timeout_s: float) -> list[ParamCheck]:
    out: list[ParamCheck] = []
    xy = p.get("MPC_XY_VEL_MAX")
    out.append(_missing("MPC_XY_VEL_MAX", "horizontal speed") if xy is None else
               _speed("horizontal speed", "forward/left", u[0:2], "MPC_XY_VEL_MAX", xy, 1,
                      "m/s"))
    for name, what in (("MPC_Z_VEL_MAX_UP", "climb speed"), ("MPC_Z_VEL_MAX_DN", "descent speed")):
        v = p.get(name)
        out.append(_missing(name, what) if v is None else
                   _speed(what, "up", u[2:3], name, v, 1, "m/s"))
    out.append(_yaw(float(u[3]), "MPC_YAWRAUTO_MAX", p.get("MPC_YAWRAUTO_MAX"), 1.0, "deg/s"))
    t, act = p.get("COM_OF_LOSS_T"), p.get("COM_OBL_RC_ACT")
    if t is None or act is None:
        out.append(_missing("COM_OF_LOSS_T/COM_OBL_RC_ACT", "station loss"))
    else:
        a = int(act)
        then = f"leaves OFFBOARD for COM_OBL_RC_ACT {a}: {PX4_OBL_ACTIONS.get(a, 'unknown')}"
        dll = p.get("NAV_DLL_ACT")
        if dll is not None and int(dll) == 0:
            then += " and stays there (NAV_DLL_ACT 0: no GCS-loss action)"
        check = _stale("COM_OF_LOSS_T", t, float(np.linalg.norm(u[0:2])), timeout_s, then)
        if a in (6, 7):
            check = ParamCheck("station loss", Verdict.REFUSE,
                               f"COM_OBL_RC_ACT {a} ({PX4_OBL_ACTIONS[a]}): a dead station "
                               f"drops the vehicle out of the sky {t:g} s later; set "
                               "COM_OBL_RC_ACT 5 (Hold) or 4 (Land)")
        elif a in (1, 2) and check.verdict is Verdict.PASS:
            check = ParamCheck("station loss", Verdict.WARN, check.detail + "; it needs a "
                               "pilot on the sticks: set COM_OBL_RC_ACT 5 (Hold) without one")
        out.append(check)
    exc = p.get("COM_RCL_EXCEPT")
    if exc is None:
        out.append(_missing("COM_RCL_EXCEPT", "RC loss in offboard"))
    elif int(exc) & 4:
        out.append(ParamCheck("RC loss in offboard", Verdict.PASS,
                              f"COM_RCL_EXCEPT {int(exc)} (bit 2 set): RC loss is ignored in "
                              "OFFBOARD"))
    else:
        rcl = p.get("NAV_RCL_ACT")
        act_s = "NAV_RCL_ACT" if rcl is None else \
            f"NAV_RCL_ACT {int(rcl)} ({PX4_RCL_ACTIONS.get(int(rcl), '?')})"
        rc_t = p.get("COM_RC_LOSS_T")
        out.append(ParamCheck("RC loss in offboard", Verdict.WARN,
                              f"COM_RCL_EXCEPT {int(exc)} (bit 2 clear): without an RC link "
                              f"the vehicle does {act_s} "
                              f"{'' if rc_t is None else f'{rc_t:g} s '}after entering "
                              "OFFBOARD; set COM_RCL_EXCEPT |= 4 to fly offboard without RC"))
    return out


def _ardupilot(p: Mapping[str, float | None], u: np.ndarray, accel_xy: float,
               timeout_s: float) -> list[ParamCheck]:
    out: list[ParamCheck] = []
    for name, what, axes, uu in (("WPNAV_SPEED", "horizontal speed", "forward/left", u[0:2]),
                                 ("WPNAV_SPEED_UP", "climb speed", "up", u[2:3]),
                                 ("WPNAV_SPEED_DN", "descent speed", "up", u[2:3])):
        v = p.get(name)
        out.append(_missing(name, what) if v is None else
                   _speed(what, axes, uu, name, v / 100.0, 100, "cm/s"))
    ang = p.get("ANGLE_MAX")
    if ang is None:
        out.append(_missing("ANGLE_MAX", "lean angle"))
    else:
        need = math.degrees(math.atan2(accel_xy, G))
        if need > ang / 100.0:
            out.append(ParamCheck("lean angle", Verdict.WARN,
                                  f"the model's step response needs {need:.0f} deg of lean "
                                  f"({accel_xy:.2g} m/s^2) > ANGLE_MAX {ang:g} cdeg: the "
                                  f"vehicle accelerates slower than the model; set ANGLE_MAX "
                                  f">= {math.ceil(need) * 100}"))
        else:
            out.append(ParamCheck("lean angle", Verdict.PASS,
                                  f"the model's step response needs {need:.0f} deg <= ANGLE_MAX "
                                  f"{ang:g} cdeg"))
    out.append(_yaw(float(u[3]), "ATC_SLEW_YAW", p.get("ATC_SLEW_YAW"), 100.0, "cdeg/s"))
    t = p.get("GUID_TIMEOUT")
    fs, fs_t = p.get("FS_GCS_ENABLE"), p.get("FS_GCS_TIMEOUT")
    if t is None:
        out.append(_missing("GUID_TIMEOUT", "station loss"))
    else:
        if fs is None or int(fs) == 0:
            then = ("hovers in GUIDED until its battery failsafe (FS_GCS_ENABLE 0: no "
                    "GCS-loss action; set FS_GCS_ENABLE 5 (Land) or 1 (RTL))")
        else:
            then = (f"hovers in GUIDED; FS_GCS_TIMEOUT {fs_t if fs_t is not None else '?'} s "
                    f"after the last station HEARTBEAT FS_GCS_ENABLE {int(fs)} does "
                    f"{AP_GCS_ACTIONS.get(int(fs), '?')}")
        check = _stale("GUID_TIMEOUT", t, float(np.linalg.norm(u[0:2])), timeout_s, then)
        if (fs is None or int(fs) == 0) and check.verdict is Verdict.PASS:
            check = ParamCheck(check.name, Verdict.WARN, check.detail)
        out.append(check)
    return out


def _fence(p: Mapping[str, float | None], reach_m: float, top_m: float) -> ParamCheck:
    """ArduCopter's fence against the mission's reach from home and highest point (m)."""
    en, kind = p.get("FENCE_ENABLE"), p.get("FENCE_TYPE")
    if en is None or kind is None:
        return _missing("FENCE_ENABLE/FENCE_TYPE", "autopilot fence")
    if int(en) == 0:
        return ParamCheck("autopilot fence", Verdict.PASS,
                          "FENCE_ENABLE 0: no fence of the vehicle's own (the station's "
                          "geofence still holds)")
    margin = p.get("FENCE_MARGIN") or 0.0
    act = int(p.get("FENCE_ACTION") or 0)
    then = f"FENCE_ACTION {act} ({AP_FENCE_ACTIONS.get(act, '?')}) would take over mid-mission"
    radius, alt = p.get("FENCE_RADIUS"), p.get("FENCE_ALT_MAX")
    if int(kind) & FENCE_CIRCLE_BIT and radius is not None and reach_m > radius - margin:
        return ParamCheck("autopilot fence", Verdict.REFUSE,
                          f"the mission reaches {reach_m:.1f} m from home > FENCE_RADIUS "
                          f"{radius:g} m - FENCE_MARGIN {margin:g} m: {then}; set FENCE_RADIUS "
                          f">= {math.ceil(reach_m + margin)}")
    if int(kind) & FENCE_ALT_MAX_BIT and alt is not None and top_m > alt - margin:
        return ParamCheck("autopilot fence", Verdict.REFUSE,
                          f"the mission climbs to {top_m:.1f} m > FENCE_ALT_MAX {alt:g} m - "
                          f"FENCE_MARGIN {margin:g} m: {then}; set FENCE_ALT_MAX >= "
                          f"{math.ceil(top_m + margin)}")
    return ParamCheck("autopilot fence", Verdict.PASS,
                      f"the mission stays inside the vehicle's fence (reach {reach_m:.1f} m, "
                      f"top {top_m:.1f} m; FENCE_TYPE {int(kind)})")


def _px4_fence(p: Mapping[str, float | None], reach_m: float, top_m: float) -> ParamCheck:
    """PX4's distance geofence against the mission's reach from home and highest point (m)."""
    hor, ver, act = p.get("GF_MAX_HOR_DIST"), p.get("GF_MAX_VER_DIST"), p.get("GF_ACTION")
    if hor is None or ver is None or act is None:
        return _missing("GF_MAX_HOR_DIST/GF_MAX_VER_DIST/GF_ACTION", "autopilot fence")
    a = int(act)
    then = f"GF_ACTION {a} ({PX4_GF_ACTIONS.get(a, '?')})"
    verdict = Verdict.WARN if a in (0, 1) else Verdict.REFUSE
    then += " would report it" if a in (0, 1) else " would take over mid-mission"
    if hor > 0 and reach_m > hor:
        return ParamCheck("autopilot fence", verdict,
                          f"the mission reaches {reach_m:.1f} m from home > GF_MAX_HOR_DIST "
                          f"{hor:g} m: {then}; set GF_MAX_HOR_DIST >= {math.ceil(reach_m)}")
    if ver > 0 and top_m > ver:
        return ParamCheck("autopilot fence", verdict,
                          f"the mission climbs to {top_m:.1f} m > GF_MAX_VER_DIST {ver:g} m: "
                          f"{then}; set GF_MAX_VER_DIST >= {math.ceil(top_m)}")
    if hor <= 0 and ver <= 0:
        return ParamCheck("autopilot fence", Verdict.PASS,
                          "GF_MAX_HOR_DIST 0, GF_MAX_VER_DIST 0: no distance fence of the "
                          "vehicle's own (the station's geofence still holds)")
    return ParamCheck("autopilot fence", Verdict.PASS,
                      f"the mission stays inside the vehicle's fence (reach {reach_m:.1f} m, "
                      f"top {top_m:.1f} m; GF_MAX_HOR_DIST {hor:g} m, GF_MAX_VER_DIST "
                      f"{ver:g} m)")


def offboard_checks(dialect: Dialect, values: Mapping[str, float | None], u_max: np.ndarray,
                    accel_xy: float, telemetry_timeout_s: float, reach_m: float = 0.0,
                    top_m: float = 0.0) -> list[ParamCheck]:
    """The checks of ``dialect`` on ``values`` (name -> value read, None: not read) for a
    mission flying ``u_max`` (4,: forward, left, up m/s, yaw rate rad/s) whose model
    accelerates horizontally at most ``accel_xy`` (m/s^2), with the station's telemetry
    timeout ``telemetry_timeout_s`` (s), reaching ``reach_m`` from home horizontally and
    ``top_m`` high (m, the fence check)."""
    u = np.abs(np.asarray(u_max, float).reshape(4))
    if dialect is Dialect.PX4:
        return _px4(values, u, telemetry_timeout_s) + [_px4_fence(values, reach_m, top_m)]
    return _ardupilot(values, u, accel_xy, telemetry_timeout_s) + [
        _fence(values, reach_m, top_m)]


def mission_checks(dialect: Dialect, values: Mapping[str, float | None],
                   mission: object) -> list[ParamCheck]:
    """:func:`offboard_checks` for a :class:`gcs.mission.Mission`."""
    m: Any = mission
    model = m.vehicle.model
    u = np.abs(np.asarray(model.u_max, float))
    accel = float(np.hypot(abs(model.F[0, 0]) * u[0], abs(model.F[1, 1]) * u[1]))
    t = np.linspace(0.0, float(m.plan.track_duration_s), 400)
    eta = m.reference.sample_many(t).eta
    reach = float(np.max(np.hypot(eta[:, 0], eta[:, 1])))
    top = max(float(np.max(eta[:, 2])), float(m.vehicle.takeoff_altitude))
    return offboard_checks(dialect, values, u, accel, float(m.safety.telemetry_timeout_s),
                           reach, top)
