"""ArduPilot (ArduCopter): mode numbers and names (from :mod:`mavcommon.ardupilot`),
MAV_CMD_DO_SET_MODE parameters (param1 = 1 custom mode, param2 = the Copter mode number), the
telemetry streams, the GUIDED velocity setpoint (MAV_FRAME_BODY_NED = 8: ArduCopter rotates it by
heading only, as PX4 does; type_mask 1479 velocity + yaw rate), and ArduCopter's sequences:

- the position estimate: ArduCopter sends LOCAL_POSITION_NED only once its EKF has an origin
  (GPS lock, ~30 s after a SITL start): the station waits for it, bounded, with progress;
- preflight: GUID_TIMEOUT (how long GUIDED keeps flying the last velocity after setpoints stop,
  3 s by default) is set to :data:`STATION_GUID_TIMEOUT_S` with PARAM_SET, confirmed by
  PARAM_VALUE, so a stalled station leaves the vehicle on a stale command no longer than PX4's
  offboard-loss failsafe would; the old value is handed to the engine to restore;
- arm in GUIDED, retried while the vehicle refuses with "PreArm: ..." (bounded);
- take-off with MAV_CMD_NAV_TAKEOFF (velocity setpoints do nothing on the ground in GUIDED),
  waiting for the altitude; the engine's climb stream then finishes the climb and the turn;
- Hold is BRAKE (stops and holds position without RC input), land is LAND;
- stream loss: GUIDED hovers after GUID_TIMEOUT without a mode change, so the station commands
  BRAKE itself when its loop stalls or telemetry goes stale (``vehicle_stream_failsafe``
  False).

The mode table is ArduCopter's; other ArduPilot vehicles (Plane, Rover) number modes
differently and are refused by :meth:`ArduPilotAutopilot.vehicle_checks`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from gcs.autopilot.base import (
    Autopilot,
    Check,
    FlightOps,
    ModeId,
    Prepared,
    TakeoffPlan,
    TargetFn,
    ops_checks,
    register,
)
from gcs.params.offboard import Dialect
from mavcommon import ardupilot as apm
from mavcommon.mav_result import MavResult

if TYPE_CHECKING:
    from gcs.link.telemetry import TelemetryState

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_CMD_NAV_TAKEOFF = 22
#: type_mask for velocity + yaw-rate setpoints (ignore position, acceleration, yaw): 0x05C7
VELOCITY_YAWRATE_TYPE_MASK = 1479
#: HEARTBEAT.type values ArduCopter reports (MAV_TYPE: quad, coaxial, heli, hexa, octo, tri,
#: dodeca, deca)
COPTER_TYPES = frozenset({2, 3, 4, 13, 14, 15, 29, 35})

# message ids (common.xml)
_ATTITUDE = 30
_LOCAL_POSITION_NED = 32
_GLOBAL_POSITION_INT = 33
_EXTENDED_SYS_STATE = 245
_SYS_STATUS = 1
_HEARTBEAT = 0

#: GUID_TIMEOUT the station sets at preflight (s): PX4's COM_OF_LOSS_T default
STATION_GUID_TIMEOUT_S = 1.0
GUID_TIMEOUT = "GUID_TIMEOUT"
#: longest wait for the first LOCAL_POSITION_NED (vehicle s): EKF GPS lock takes ~30-36 s
STATE_WAIT_S = 120.0
#: progress line every this long while waiting (vehicle s)
PROGRESS_EVERY_S = 5.0
#: longest time arming is retried while PreArm says not ready (vehicle s)
ARM_RETRY_S = 60.0
#: wait between arming attempts (vehicle s)
ARM_RETRY_EVERY_S = 2.0
#: NAV_TAKEOFF is done when the altitude is within this of the target (m)
TAKEOFF_ALT_TOL_M = 0.2
#: the slowest climb the take-off wait budgets for (m/s; ArduCopter climbs at ~1-2.5 m/s)
TAKEOFF_MIN_SPEED = 0.5


class ArduPilotAutopilot(Autopilot):
    """ArduCopter (HEARTBEAT.autopilot 3); modes are ``(mode_number,)``."""

    name = "ArduPilot"
    mav_autopilot = apm.AUTOPILOT_ARDUPILOTMEGA
    external_mode = (apm.GUIDED,)
    hold_mode = (apm.BRAKE,)
    land_mode = (apm.LAND,)
    setpoint_frame = apm.FRAME_BODY_NED
    setpoint_type_mask = VELOCITY_YAWRATE_TYPE_MASK
    vehicle_stream_failsafe = False
    stream_timeout_param = GUID_TIMEOUT
    notes = (
        "ArduPilot SITL talks on TCP 5760 (--connect tcp:127.0.0.1:5760) or, started with "
        "--serial0 udpclient:127.0.0.1:14550, UDP 14550 (--connect udpin:0.0.0.0:14550).",
        "Copter only; setpoints fly in GUIDED, Hold is BRAKE, land is LAND (modes by number).",
        "The station waits (up to 120 s) for LOCAL_POSITION_NED, which ArduCopter sends only "
        "once its EKF has GPS (~30 s after a SITL start), and retries arming while PreArm "
        "checks fail (up to 60 s).",
        "Take-off: MAV_CMD_NAV_TAKEOFF to the mission's take-off altitude (ArduCopter's own "
        "climb speed, not takeoff_speed), then the station turns to the start heading.",
        "Preflight sets GUID_TIMEOUT to 1 s (3 s default; restored at the end unless "
        "--keep-guid-timeout): killed, the station leaves the vehicle flying its last velocity "
        "for 1 s, then hovering in GUIDED; stalled, the station commands BRAKE itself.",
    )

    # ------------------------------------------------------------------ link level
    def mode_name(self, custom_mode: int) -> str:
        return apm.copter_mode_name(custom_mode)

    def custom_mode(self, mode: ModeId) -> int:
        return _number(mode)

    def in_mode(self, custom_mode: int, mode: ModeId) -> bool:
        return int(custom_mode) == _number(mode)

    def set_mode_params(self, mode: ModeId) -> tuple[float, float, float]:
        return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(_number(mode)), 0.0

    def telemetry_rates(self, state_rate_hz: float) -> dict[int, float]:
        fast = float(state_rate_hz)
        return {
            _ATTITUDE: fast,
            _LOCAL_POSITION_NED: fast,
            _EXTENDED_SYS_STATE: 5.0,
            _SYS_STATUS: 2.0,
            _HEARTBEAT: 2.0,
            # the vehicle's own lat/lon in the tlog (as PX4 streams it): a replay on a map,
            # and the check of the station's projection against the vehicle's local frame
            _GLOBAL_POSITION_INT: 2.0,
        }

    def vehicle_checks(self, st: TelemetryState) -> list[Check]:
        copter = st.vehicle_type in COPTER_TYPES
        return [
            Check(
                "vehicle type",
                copter,
                f"MAV_TYPE {st.vehicle_type}: ArduCopter"
                if copter
                else f"MAV_TYPE {st.vehicle_type} is not a Copter: its mode numbers are not "
                "ArduCopter's",
            )
        ]

    # ------------------------------------------------------------------ sequences
    def state_wait_s(self) -> float:
        return STATE_WAIT_S

    def await_state(
        self, ops: FlightOps, ready: Callable[[TelemetryState], bool]
    ) -> TelemetryState | None:
        """Wait up to :data:`STATE_WAIT_S` for ``ready`` with a progress event every
        :data:`PROGRESS_EVERY_S` (both vehicle s, measured on the wall clock scaled)."""
        link = ops.link()
        t0 = time.monotonic()
        waited = 0.0
        while waited < STATE_WAIT_S:
            st = link.wait_for(ready, PROGRESS_EVERY_S / ops.time_scale)
            if st is not None:
                if waited > 0:
                    ops.emit("position", f"position estimate after {waited:.0f} s")
                return st
            waited = (time.monotonic() - t0) * ops.time_scale
            have = link.telemetry()
            missing = "LOCAL_POSITION_NED" if have.pos_ned is None else "full telemetry"
            ops.emit(
                "waiting",
                f"waiting for {missing} ({waited:.0f} s of {STATE_WAIT_S:.0f} s): ArduCopter "
                "sends its position once the EKF has GPS (~30 s after start)",
            )
        return None

    def prepare(self, ops: FlightOps) -> Prepared:
        """GUID_TIMEOUT set (:meth:`_guid_timeout`), then the offboard parameters read and
        checked against the mission (WPNAV_SPEED*, ANGLE_MAX, ATC_SLEW_YAW, GUID_TIMEOUT and
        FS_GCS_*: :mod:`gcs.params.offboard`)."""
        done = self._guid_timeout(ops)
        return Prepared(done.checks + tuple(ops_checks(ops, Dialect.ARDUPILOT)),
                        done.changed_params)

    def _guid_timeout(self, ops: FlightOps) -> Prepared:
        """GUID_TIMEOUT -> :data:`STATION_GUID_TIMEOUT_S`, confirmed by PARAM_VALUE; the
        previous value is returned for the engine to restore."""
        link = ops.link()
        timeout = ops.wall(1.0, 1.0)
        old = link.get_param(GUID_TIMEOUT, timeout_wall_s=timeout)
        if old is None:
            return Prepared(
                (Check("failsafe", False, f"{GUID_TIMEOUT} not read (no PARAM_VALUE)"),)
            )
        want = STATION_GUID_TIMEOUT_S
        if math.isclose(old, want, abs_tol=1e-3):
            return Prepared(
                (
                    Check(
                        "failsafe",
                        True,
                        f"{GUID_TIMEOUT} {old:g} s: a stale GUIDED setpoint "
                        f"is flown at most {old:g} s",
                    ),
                )
            )
        got = link.set_param(GUID_TIMEOUT, want, timeout_wall_s=timeout)
        if got is None or not math.isclose(got, want, abs_tol=1e-3):
            return Prepared(
                (
                    Check(
                        "failsafe",
                        False,
                        f"{GUID_TIMEOUT} {old:g} s could not be set to {want:g} s "
                        f"(vehicle reports {got}): a stalled station would leave the vehicle "
                        f"on its last velocity for {old:g} s",
                    ),
                )
            )
        ops.emit("param", f"{GUID_TIMEOUT} {old:g} -> {want:g} s (confirmed)")
        return Prepared(
            (
                Check(
                    "failsafe",
                    True,
                    f"{GUID_TIMEOUT} {old:g} -> {want:g} s: a stale GUIDED "
                    f"setpoint is flown at most {want:g} s",
                ),
            ),
            {GUID_TIMEOUT: float(old)},
        )

    def arm(self, ops: FlightOps) -> None:
        """GUIDED, then arm; while the vehicle refuses with "PreArm: ..." retry every
        :data:`ARM_RETRY_EVERY_S` for up to :data:`ARM_RETRY_S` (progress events)."""
        link = ops.link()
        ops.set_mode(self.external_mode, self.external_name)
        start = time.monotonic()
        while True:
            t_cmd = time.monotonic()
            ok, res = link.arm(True, timeout_wall_s=ops.wall(3.0))
            if ok:
                return
            # ArduPilot says why in STATUSTEXTs around the ACK: let them arrive
            link.wait_for(lambda s: False, min(0.3, ops.wall(0.3, 0.05)))
            why = link.recent_statustext(t_cmd)
            reason = f"arming refused (ACK {res.result_name})" + (f": {why}" if why else "")
            not_ready = "prearm" in why.lower() or res.result in (
                MavResult.TEMPORARILY_REJECTED,
                MavResult.FAILED,
            )
            waited = (time.monotonic() - start) * ops.time_scale
            if not not_ready or res.result is None:
                ops.fail(reason)
            if waited + ARM_RETRY_EVERY_S > ARM_RETRY_S:
                ops.fail(f"{reason} (still refused after {waited:.0f} s of retries)")
            ops.emit(
                "arming",
                f"{reason}; the vehicle is not ready yet: retrying ({waited:.0f} s of "
                f"{ARM_RETRY_S:.0f} s)",
                "warning",
            )
            ops.wait_for_state(lambda s: False, ARM_RETRY_EVERY_S)

    def lift_off(self, ops: FlightOps, plan: TakeoffPlan) -> None:
        """GUIDED (armed), MAV_CMD_NAV_TAKEOFF to ``plan.altitude`` (m above home), wait until
        within :data:`TAKEOFF_ALT_TOL_M` of it (fails if the vehicle disarms or leaves GUIDED)."""
        link = ops.link()
        if not self.in_external(link.telemetry().custom_mode):
            ops.set_mode(self.external_mode, self.external_name)
        alt = float(plan.altitude)
        res = link.command_long(
            MAV_CMD_NAV_TAKEOFF,
            (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt),
            timeout_wall_s=max(0.5, 1.0 / ops.time_scale),
        )
        if not res.accepted:
            ops.fail(f"NAV_TAKEOFF to {alt:.2f} m refused (ACK {res.result_name})")
        ops.emit("takeoff", f"NAV_TAKEOFF to {alt:.2f} m accepted; climbing")
        budget = alt / TAKEOFF_MIN_SPEED + 15.0

        def done(s: TelemetryState) -> bool:
            if not s.armed or not self.in_external(s.custom_mode):
                return True
            return s.has_state() and s.state_enu()[2] >= alt - TAKEOFF_ALT_TOL_M

        st = ops.wait_for_state(done, budget)
        if st is None:
            z = link.telemetry().state_enu()[2] if link.telemetry().has_state() else float("nan")
            ops.fail(f"take-off: {z:.2f} m after {budget:.0f} s, not {alt:.2f} m")
        if not st.armed:
            ops.fail("take-off: the vehicle disarmed")
        if not self.in_external(st.custom_mode):
            ops.fail(f"take-off: vehicle left GUIDED (now {st.mode_name})")

    def enter_external(self, ops: FlightOps, target_fn: TargetFn) -> None:
        """GUIDED, confirmed from HEARTBEAT. ArduCopter needs no stream first: entering GUIDED
        it holds its stopping point until the first setpoint."""
        link = ops.link()
        if not self.in_external(link.telemetry().custom_mode):
            ops.set_mode(self.external_mode, self.external_name)
        ops.emit("offboard", "GUIDED confirmed from HEARTBEAT")


def _number(mode: ModeId) -> int:
    if len(mode) != 1:
        raise ValueError(f"an ArduPilot mode is (number,), got {mode!r}")
    return int(mode[0])


ARDUPILOT = register(ArduPilotAutopilot())
