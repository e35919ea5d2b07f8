"""The mock's message handlers: commands (COMMAND_LONG/INT), setpoints, parameters, modes,
the mission protocol (:mod:`sitl_mock.mission_store`).

:class:`Commands` acts on one valid, parsed message for the server (:meth:`Commands.dispatch`):
answers go out through the server's links, vehicle effects through :class:`sitl_mock.vehicle.
Vehicle`, and the autopilot-specific mode commands through the server's dialect
(:mod:`sitl_mock.px4`). Units as on the wire (NED/FRD m, m/s, rad; NAV_TAKEOFF altitude AMSL m).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from . import vehicle as V
from .links import Link
from .lockstep import grant_name
from .mission_store import MissionStore
from .onboard_log import OnboardLogs
from .params import ParamError, ParamTypeMismatch
from .telemetry import AUTOPILOT_VERSION, HOME_POSITION, set_interval

if TYPE_CHECKING:
    from .server import MockServer

# commands
CMD_NAV_RTL, CMD_NAV_LAND, CMD_NAV_TAKEOFF = 20, 21, 22
CMD_DO_SET_MODE, CMD_ARM_DISARM, CMD_GET_HOME = 176, 400, 410
CMD_GET_MSG_INTERVAL, CMD_SET_MSG_INTERVAL, CMD_REQUEST_MESSAGE = 510, 511, 512
CMD_REQUEST_CAPABILITIES = 520
#: HEARTBEAT's message id
HEARTBEAT_ID = 0


def _s(value: Any) -> str:
    """pymavlink char[] field -> str."""
    if isinstance(value, bytes | bytearray):
        return value.split(b"\0", 1)[0].decode("utf-8", "replace")
    return str(value).split("\0", 1)[0]



class Commands:
    """Handlers of incoming messages for ``server`` (its vehicle, params, links, dialect)."""

    def __init__(self, server: MockServer) -> None:
        self.srv = server
        #: the onboard flight logs (recorded from the vehicle's steps, served on LOG_*)
        self.onboard = OnboardLogs(server)
        #: the mission, fence and rally lists and the mission protocol (the dialect's rules)
        self.missions = MissionStore(
            server.dialect.mission_rules, server.emit, server.vehicle.say,
            lambda: server.cfg.home, lambda: server.links)

    def _for_us(self, m: Any) -> bool:
        ts = int(getattr(m, "target_system", 0))
        tc = int(getattr(m, "target_component", 0))
        if ts not in (0, self.srv.sysid) or tc not in (0, 1):
            self.srv.count("other_target")
            return False
        return True

    def dispatch(self, link: Link, m: Any) -> None:
        """Act on one valid message."""
        mtype = m.get_type()
        if m.get_srcSystem() == self.srv.sysid and m.get_srcComponent() == 1:
            self.srv.count("own_echo")
            return
        if mtype == "HEARTBEAT":
            if m.type == mavlink.MAV_TYPE_GCS:
                self.srv.vehicle.gcs_heartbeat()
                self.srv.on_gcs_heartbeat(link)
            return
        if mtype == "NAMED_VALUE_INT" and grant_name(m) is not None:
            self.srv.lockstep_grant(link, m)
            return
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            if not self._for_us(m):
                return
            if not link.take_token():
                self.srv.count("command_flood")
                self.srv.notice("flood", V.SEV_WARNING, "Command flood: dropping commands")
                return
            self.handle_command(link, m)
            return
        if mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_us(m):
                self.handle_setpoint(link, m)
            return
        if mtype == "PARAM_REQUEST_LIST":
            if self._for_us(m):
                for i in range(len(self.srv.params)):
                    self.srv.emit(link, self._param_value(link.mav, i))
            return
        if mtype == "PARAM_REQUEST_READ":
            if self._for_us(m):
                self.handle_param_read(link, m)
            return
        if mtype == "PARAM_SET":
            if self._for_us(m):
                self.handle_param_set(link, m)
            return
        if mtype == "SET_MODE":
            if int(m.target_system) == self.srv.sysid:
                self.srv.dialect.set_mode_message(
                    self.srv.vehicle, int(m.base_mode), int(m.custom_mode))
            return
        if mtype == "REQUEST_DATA_STREAM" and self.srv.dialect.data_streams:
            if self._for_us(m):
                self.srv.dialect.request_data_stream(
                    link, int(m.req_stream_id), float(m.req_message_rate), bool(m.start_stop))
            return
        if mtype == "TIMESYNC":
            if int(m.tc1) == 0:
                t_ns = int(self.srv.vehicle.t * 1e9)
                self.srv.emit(link, link.mav.timesync_encode(t_ns, int(m.ts1)))
            return
        if mtype in ("LOG_REQUEST_LIST", "LOG_REQUEST_DATA", "LOG_REQUEST_END", "LOG_ERASE"):
            if self._for_us(m):
                self.onboard.handle(link, m)
            return
        if mtype.startswith("MISSION_") and mtype != "MISSION_CURRENT":
            if self._for_us(m):
                self.missions.now = self.srv.vehicle.t
                if not self.missions.handle(link, m):
                    self.srv.count(f"ignored_{mtype.lower()}")
            return
        self.srv.count(f"ignored_{mtype.lower()}")

    # ------------------------------------------------------------------ handlers
    def handle_setpoint(self, link: Link, m: Any) -> None:
        v = self.srv.vehicle
        sp, _reason = v.offer_setpoint(
            int(m.coordinate_frame), int(m.type_mask), (m.x, m.y, m.z), (m.vx, m.vy, m.vz),
            float(m.yaw), float(m.yaw_rate),
        )
        if sp is None:
            self.srv.count("setpoint_rejected")
            return
        if self.srv.log is not None:
            self.srv.log.setpoint(
                [f"{v.t:.4f}", link.index, int(m.coordinate_frame), int(m.type_mask)]
                + [f"{float(a):.5f}" for a in (m.x, m.y, m.z, m.vx, m.vy, m.vz, m.yaw, m.yaw_rate)]
                + [f"{a:.5f}" for a in sp.u_flu]
                + [int(sp.clamped), self.srv.dialect.mode_name(v)]
            )

    def _ack(self, link: Link, m: Any, command: int, result: int, param2: int = 0) -> None:
        self.srv.emit(link, link.mav.command_ack_encode(
            command, result, 0, param2, m.get_srcSystem(), m.get_srcComponent()
        ))

    def handle_command(self, link: Link, m: Any) -> None:
        v = self.srv.vehicle
        cmd = int(m.command)
        p = [float(m.param1), float(m.param2), float(m.param3), float(m.param4)]
        if m.get_type() == "COMMAND_INT":
            p += [float(m.x), float(m.y), float(m.z)]
        else:
            p += [float(m.param5), float(m.param6), float(m.param7)]
        reason = ""
        follow: list[int] = []
        result = V.UNSUPPORTED
        if cmd == CMD_ARM_DISARM:
            arming = p[0] >= 0.5
            magic = self.srv.dialect.force_magic if arming else V.FORCE_MAGIC
            force = int(round(p[1])) == magic if math.isfinite(p[1]) else False
            if arming:
                result, reason = v.arm(force)
            else:
                result, reason = v.disarm(force)
        elif cmd == CMD_NAV_TAKEOFF:
            frame = int(m.frame) if m.get_type() == "COMMAND_INT" else None
            result, reason = self.srv.dialect.handle_takeoff(v, frame, p[6],
                                                             self.srv.cfg.home[2])
        elif cmd == CMD_NAV_LAND:
            result, reason = v.land()
        elif cmd == CMD_NAV_RTL:
            result, reason = v.rtl()
        elif cmd == CMD_DO_SET_MODE:
            result, reason = self.srv.dialect.do_set_mode(v, p[0], p[1], p[2])
        elif cmd == CMD_SET_MSG_INTERVAL:
            result, reason = self._set_interval(link, p[0], p[1])
        elif cmd == CMD_GET_MSG_INTERVAL:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
            if self.srv.telemetry.build(link.mav, msg_id) is None and msg_id != AUTOPILOT_VERSION:
                result = V.DENIED
            else:
                result = V.ACCEPTED
                iv = link.intervals.get(msg_id, 0.0)
                self._ack(link, m, cmd, result)
                self.srv.emit(link, link.mav.message_interval_encode(
                    msg_id, int(iv * 1e6) if iv > 0 else -1))
                return
        elif cmd in (CMD_REQUEST_MESSAGE, CMD_REQUEST_CAPABILITIES, CMD_GET_HOME):
            msg_id = {CMD_REQUEST_CAPABILITIES: AUTOPILOT_VERSION, CMD_GET_HOME: HOME_POSITION}.get(
                cmd, int(p[0]) if math.isfinite(p[0]) else -1
            )
            if 0 <= msg_id < 1 << 24 and self.srv.telemetry.build(link.mav, msg_id) is not None:
                result = V.ACCEPTED
                follow.append(msg_id)
            else:
                result = V.UNSUPPORTED
        else:
            self.srv.count("unsupported_command")
        self._ack(link, m, cmd, result)
        if reason:
            v.say(V.SEV_CRITICAL if result != V.ACCEPTED else V.SEV_WARNING, reason)
        for msg_id in follow:
            if not self.srv.dialect.message_available(v, msg_id):
                continue  # accepted, but nothing to send yet (e.g. no position before GPS)
            msg = self.srv.telemetry.build(link.mav, msg_id)
            if msg is not None:
                self.srv.emit(link, msg)

    def _set_interval(self, link: Link, msg_id_f: float, interval_us: float) -> tuple[int, str]:
        if not (math.isfinite(msg_id_f) and math.isfinite(interval_us)):
            return V.DENIED, "SET_MESSAGE_INTERVAL: non-finite parameters"
        msg_id = int(msg_id_f)
        if msg_id == HEARTBEAT_ID and self.srv.dialect.name == "px4":
            # PX4 (mavlink_receiver.cpp set_message_interval): HEARTBEAT's interval is fixed
            # (1 Hz), the request returns PX4_ERROR, acknowledged MAV_RESULT_FAILED
            return V.FAILED, ""
        if msg_id == AUTOPILOT_VERSION or self.srv.telemetry.build(link.mav, msg_id) is None:
            return V.DENIED, f"SET_MESSAGE_INTERVAL: message {msg_id} not streamable"
        set_interval(link, msg_id, interval_us, self.srv.vehicle.t)
        self.srv.dialect.interval_set(link, msg_id, interval_us)
        return V.ACCEPTED, ""

    def _param_value(self, mav: mavlink.MAVLink, index: int) -> Any:
        d = self.srv.params.definition(index)
        value, ptype = self.srv.dialect.encode_param(d, self.srv.params[d.name])
        return mav.param_value_encode(d.name.encode(), value, ptype, len(self.srv.params), index)

    def handle_param_read(self, link: Link, m: Any) -> None:
        idx = int(m.param_index)
        try:
            if idx < 0:
                idx = self.srv.params.index_of(self.srv.params.definition(_s(m.param_id)).name)
            self.srv.emit(link, self._param_value(link.mav, idx))
        except (ParamError, KeyError) as exc:
            self.srv.count("param_unknown")
            self.srv.notice(f"param:{_s(m.param_id)}", V.SEV_WARNING, f"Param read: {exc}", 1.0)

    def handle_param_set(self, link: Link, m: Any) -> None:
        name = _s(m.param_id)
        try:
            d = self.srv.params.definition(name)
        except ParamError as exc:
            self.srv.count("param_unknown")
            self.srv.notice(f"param:{name}", V.SEV_WARNING, f"Param set: {exc}", 1.0)
            return
        try:
            self.srv.params.set(name, self.srv.dialect.decode_param(
                d, float(m.param_value), int(m.param_type)))
        except ParamTypeMismatch as exc:  # PX4: ignored, no PARAM_VALUE
            self.srv.count("param_type_mismatch")
            self.srv.vehicle.say(V.SEV_WARNING, f"Param set: {exc}")
            return
        except ParamError as exc:
            self.srv.count("param_rejected")
            self.srv.vehicle.say(V.SEV_WARNING, f"Param set: {exc}")
        self.srv.emit(link, self._param_value(link.mav, self.srv.params.index_of(name)))
