"""The mock's event loop: one thread owning the vehicle, the links, the clock and the log.

Rooms: :mod:`sitl_mock.links` (UDP, loss, latency, signing), :mod:`sitl_mock.telemetry`
(message builders, stream schedules), :mod:`sitl_mock.commands` (command, setpoint, parameter
handlers), :mod:`sitl_mock.px4` (the autopilot dialect), :mod:`sitl_mock.clock` (simulated
time). The loop: ``select`` with a timeout until the next scheduled message (no busy wait);
each iteration integrates the plant in fixed physics steps up to the clock's target, bounded
per iteration (a stalled process freezes the world, it never jumps); all messages carry
simulated time and all rates, timers and delays are simulated time.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import signal
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from controller import frames
from controller.model import QuadModel

from . import lockstep as LS
from . import vehicle as V
from .clock import SimClock
from .commands import Commands
from .links import Link, LinkSet, LinkSpec
from .log import FlightLog
from .params import ParamStore
from .plant import PlantParams
from .px4 import Dialect, Px4Dialect
from .telemetry import Telemetry, due_messages, next_due

__all__ = ["LinkSpec", "MockConfig", "MockServer"]

#: Longest wall wait in ``select`` (s): housekeeping and SIGTERM handling stay responsive.
MAX_WAIT_WALL_S = 0.1


@dataclass
class MockConfig:
    """Everything the server needs (built by ``cli.py``)."""

    links: list[LinkSpec]
    sysid: int = 1
    speed: float = 1.0
    model: QuadModel = field(default_factory=QuadModel)
    takeoff_alt: float | None = None
    takeoff_speed: float | None = None
    land_speed: float | None = None
    signing_key: bytes | None = None
    log_dir: Path | None = None
    loss: float = 0.0
    latency_ms: float = 0.0
    #: --blackout windows: (start, end) simulated s
    blackouts: tuple[tuple[float, float], ...] = ()
    wind_enu: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust: float = 0.0
    mismatch: float = 0.0
    noise: float = 0.0
    seed: int | None = None
    home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
    heading_deg: float = 90.0  # initial compass heading (NED yaw, deg); 90 = east = ENU yaw 0
    physics_hz: float = 250.0
    state_log_hz: float = 50.0
    params: dict[str, float] = field(default_factory=dict)
    #: most simulated time (s) one loop iteration may advance; None: sitl_mock.clock.tick_bound
    max_tick_sim_s: float | None = None
    #: ``--plant``: velocity-loop plant parameters (sitl_mock.plant); None = the model
    plant: PlantParams | None = None
    #: ``--lockstep``: the world advances only on the station's grants (sitl_mock.lockstep)
    lockstep: bool = False
    #: ``--battery-swap``: a full battery at every disarm
    battery_swap: bool = False
    #: ``--carry-home``: back on home at every disarm on the ground
    carry_home: bool = False


class MockServer:
    """The vehicle process: owns the vehicle, the links, the log; :meth:`run` is the loop."""

    def __init__(self, cfg: MockConfig, dialect: Dialect | None = None) -> None:
        if cfg.speed <= 0 or not math.isfinite(cfg.speed):
            raise ValueError(f"speed must be > 0, got {cfg.speed}")
        if cfg.lockstep and cfg.seed is None:
            cfg.seed = LS.DEFAULT_LOCKSTEP_SEED
        self.cfg = cfg
        self.sysid = cfg.sysid
        self.speed = float(cfg.speed)
        self.dialect: Dialect = dialect or Px4Dialect()
        self.params = ParamStore(self.dialect.param_defs)
        plant = V.PlantOptions(
            wind_enu=np.array(cfg.wind_enu, float),
            gust_sigma=float(cfg.gust),
            mismatch=float(cfg.mismatch),
            seed=cfg.seed,
            loop=cfg.plant,
        )
        self.params.set(self.dialect.sysid_param, cfg.sysid)
        self.vehicle = self.dialect.make_vehicle(cfg.model, self.params, plant, cfg.physics_hz)
        self.vehicle.x[3] = frames.yaw_ned_to_enu(math.radians(cfg.heading_deg))
        self.vehicle.hold_yaw = float(self.vehicle.x[3])
        self.vehicle.battery_swap = bool(cfg.battery_swap)
        self.vehicle.carry_home = bool(cfg.carry_home)
        startup = self.dialect.startup_params(cfg.takeoff_alt, cfg.takeoff_speed, cfg.land_speed)
        for name, value in startup.items():
            self.params.set(name, value)
        for name, value in cfg.params.items():
            self.params.set(name, value)
        self.rng = np.random.default_rng(cfg.seed)  # telemetry noise + link loss
        self.epoch_start = LS.LOCKSTEP_EPOCH_S if cfg.lockstep else time.time()
        self.log = FlightLog(cfg.log_dir, self.epoch_start) if cfg.log_dir else None
        self.stats: dict[str, int] = {}
        self.rx_count = 0
        self.linkset = LinkSet(
            cfg.links, cfg.sysid, self.dialect.default_rates, self.count, self.rng, loss=cfg.loss,
            latency_s=cfg.latency_ms / 1000.0, signing_key=cfg.signing_key,
            blackouts=cfg.blackouts,
            on_frame=self.log.frame if self.log is not None else None,
        )
        self.links: list[Link] = self.linkset.links
        self.dialect.setup_links(self.links, self.params)
        self.telemetry = Telemetry(self.vehicle, self.dialect, cfg.sysid, cfg.home, cfg.noise,
                                   self.rng, self.epoch_start)
        self.commands = Commands(self)
        self.clock = SimClock(self.speed, cfg.max_tick_sim_s)
        self._now_sim = 0.0  # latest now_sim() returned (monotone)
        self.stopping = False
        self.next_state_log = 0.0
        self._next_flush = 0.0
        self._last_notice: dict[str, float] = {}
        self._errors_printed = 0
        #: lockstep: on (the world waits for grants) until the station is seen gone
        self.lockstep = bool(cfg.lockstep)
        self.ls_master: Link | None = None  # the link whose grants count (the first to grant)
        self.ls_grants = 0
        self.ls_halt_wall = time.monotonic()  # when the world last halted
        self.ls_noticed = False  # the halt notice was given for this halt
        self._ls_probe_wall = 0.0
        self._ls_gone_t: float | None = None  # vehicle time the station was seen gone
        self._ls_heard: set[int] = set()  # links a GCS spoke on before the first grant
        self._lpn_sent_t = -1.0  # vehicle time of the last LOCAL_POSITION_NED to the master

    # ------------------------------------------------------------------ time
    def sync_physics(self) -> None:
        """Integrate the plant in fixed steps up to the clock's target for now (bounded by
        the current tick: see :mod:`sitl_mock.clock`). In lockstep only grants advance it."""
        if self.lockstep:
            return
        v = self.vehicle
        target = self.clock.target()
        while v.t + v.physics_dt <= target + 1e-12:
            self._physics_step()

    def _physics_step(self) -> None:
        """One fixed physics step, and the state log's row when one is due."""
        v = self.vehicle
        v.step(v.physics_dt)
        if self.log is not None and v.t >= self.next_state_log:
            self._log_state()
            log_period = 1.0 / self.cfg.state_log_hz
            self.next_state_log += log_period
            if self.next_state_log < v.t:
                self.next_state_log = v.t + log_period

    def _log_state(self) -> None:
        v = self.vehicle
        assert self.log is not None
        self.log.state(
            [f"{v.t:.4f}"] + [f"{a:.5f}" for a in v.x] + [f"{a:.5f}" for a in v.u_cmd]
            + [self.dialect.mode_name(v), int(v.armed), v.landed_state()]
        )

    # ------------------------------------------------------------------ stats
    def count(self, key: str, n: int = 1) -> None:
        self.stats[key] = self.stats.get(key, 0) + n

    def notice(self, key: str, severity: int, text: str, every_s: float = 5.0) -> None:
        """STATUSTEXT, at most once per ``every_s`` simulated s per key."""
        last = self._last_notice.get(key, -1e9)
        if self.vehicle.t - last >= every_s:
            self._last_notice[key] = self.vehicle.t
            self.vehicle.say(severity, text)

    def summary(self) -> dict[str, Any]:
        v = self.vehicle
        c = v.counters
        rejected = {k: n for k, n in sorted(self.stats.items()) if not k.startswith("ignored_")}
        ignored = {k[len("ignored_"):]: n for k, n in sorted(self.stats.items())
                   if k.startswith("ignored_")}
        sig = {k[len("signing_"):]: n for k, n in self.stats.items() if k.startswith("signing_")}
        cpu = os.times()
        return {
            "sim_time_s": round(v.t, 4),
            "wall_time_s": round(self.clock.wall_elapsed(), 3),
            "speed": self.speed,
            "sysid": self.sysid,
            "cpu_user_s": cpu.user,
            "cpu_system_s": cpu.system,
            "rx_messages": self.rx_count,
            "tx_messages": self.linkset.tx_count,
            "rejected": rejected,
            "ignored_messages": ignored,
            "signing_rejections": sig,
            "setpoints_accepted": c.setpoints_accepted,
            "setpoints_rejected": dict(c.setpoints_rejected),
            "umax": {
                "limit": v.u_max.tolist(),
                "violations": c.umax_violations,
                "violations_per_axis": {
                    ax: n for ax, n in zip(("fwd", "left", "up", "yaw"),
                                           c.umax_violations_axis, strict=True)
                },
                "worst_excess": c.umax_worst_excess,
            },
            "failsafes": list(c.failsafes),
            "mode_changes": c.mode_changes,
            "arms": c.arms,
            "disarms": c.disarms,
            "time_slips": self.clock.slips,
            "lockstep": {"enabled": bool(self.cfg.lockstep), "grants": self.ls_grants,
                         "station_gone": self.stats.get("lockstep_station_gone", 0) > 0,
                         "station_gone_t_s": self._ls_gone_t},
            "time_slipped_s": round(self.clock.slipped_s, 4),
            "max_tick_sim_s": self.clock.max_tick_s,
            "final": {
                "mode": self.dialect.mode_name(v),
                "armed": v.armed,
                "state_enu_flu": [round(float(a), 5) for a in v.x],
            },
            "missions": self.commands.missions.summary(),
            **self.dialect.summary_extra(v),
        }

    # ------------------------------------------------------------------ sending
    def emit(self, link: Link, msg: Any) -> None:
        """Pack ``msg`` for ``link`` and send it (subject to --loss / --latency-ms)."""
        try:
            buf = msg.pack(link.mav)
        except Exception as exc:  # a bug in a builder must not kill the loop
            self._report_error(f"pack {msg.get_type()}: {exc}")
            return
        self.linkset.emit(link, buf, self.now_sim())

    def now_sim(self) -> float:
        """Simulated time of this instant (s): the physics runs on a fixed grid, up to one
        step behind; latency queues and the traffic log are stamped with the instant itself,
        so a --latency-ms delay is never served short by that lag."""
        if self.lockstep:
            self._now_sim = max(self._now_sim, self.vehicle.t)
        else:
            self._now_sim = max(self._now_sim, self.vehicle.t, self.clock.target())
        return self._now_sim

    def send_statustexts(self) -> None:
        ev = self.vehicle.events
        while ev:
            severity, text = ev.popleft()
            for link in self.links:
                self.emit(link, link.mav.statustext_encode(severity, text.encode()[:50]))

    def send_due_telemetry(self) -> None:
        t = self.vehicle.t
        for link in self.links:
            for msg_id in due_messages(link, t):
                if not self.dialect.message_available(self.vehicle, msg_id):
                    continue
                msg = self.telemetry.build(link.mav, msg_id)
                if msg is not None:
                    self.emit(link, msg)
                    if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED and (
                        link is self.ls_master
                    ):
                        self._lpn_sent_t = t

    def next_wakeup_wall(self) -> float:
        """Wall seconds to wait for input: until the next scheduled message or delayed
        datagram, at most half a tick's bound (so an idle loop never slips) and 0.1 s."""
        wake = [t for t in (next_due(self.links), self.linkset.next_release()) if t is not None]
        wait = min(MAX_WAIT_WALL_S, 0.5 * self.clock.max_tick_s / self.speed)
        if wake:
            wait = min(wait, self.clock.wall_until(min(wake)))
        return max(wait, 0.0)

    # ------------------------------------------------------------------ receiving
    def on_datagram(self, link: Link, data: bytes, addr: tuple[str, int]) -> None:
        """A UDP datagram arrived on ``link`` (applies --loss and --latency-ms)."""
        clock = b""
        if self.cfg.lockstep and b"\xfc" in data:  # 252: a NAMED_VALUE_INT may be in it
            data, clock = LS.split_clock_frames(data)
        if data and self.linkset.accept(link, data, addr, self.now_sim()):
            self.process_datagram(link, data, addr)
        if clock:
            self.process_datagram(link, clock, addr)

    def process_datagram(self, link: Link, data: bytes, addr: tuple[str, int]) -> None:
        self.sync_physics()
        link.reset_parser()
        try:
            msgs = link.mav.parse_buffer(data) or []
        except Exception:  # robust_parsing should prevent this; never crash on input
            self.count("parse_errors")
            msgs = []
        if link.mav.buf_len() > 0:
            self.count("truncated_frames")
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data):
                self._classify_bad(m)
                continue
            if isinstance(m, mavlink.MAVLink_unknown):
                self.count("unknown_msgid")
                continue
            self.rx_count += 1
            link.target = addr
            if self.log is not None:
                self.log.frame(self.now_sim(), m.get_msgbuf())
            try:
                self.commands.dispatch(link, m)
            except Exception as exc:
                self.count("handler_errors")
                self._report_error(f"handling {m.get_type()}: {exc}\n{traceback.format_exc()}")
        self.send_statustexts()

    def _classify_bad(self, m: Any) -> None:
        reason = str(getattr(m, "reason", ""))
        data = bytes(getattr(m, "data", b""))
        if "signature" in reason.lower():
            signed = len(data) > 2 and data[0] == 0xFD and bool(data[2] & 0x01)
            key = "signing_bad_signature" if signed else "signing_unsigned"
            self.count(key)
            what = "badly signed" if signed else "unsigned"
            self.notice(key, V.SEV_WARNING, f"Signing: rejected {what} message(s)")
        elif "crc" in reason.lower():
            self.count("bad_crc")
        elif "prefix" in reason.lower():
            self.count("bad_prefix")
        elif "length" in reason.lower():
            self.count("bad_length")
        elif "incompat" in reason.lower():
            self.count("bad_incompat_flags")
        else:
            self.count("bad_other")

    def _report_error(self, text: str) -> None:
        if self._errors_printed < 20:
            self._errors_printed += 1
            print(f"sitl-mock: internal error {text}", file=sys.stderr, flush=True)

    # ------------------------------------------------------------------ loop
    def _release_delayed(self) -> None:
        for link, data, addr in self.linkset.release(self.vehicle.t):
            self.process_datagram(link, data, addr)

    def _housekeeping(self) -> None:
        now = time.monotonic()
        if now >= self._next_flush:
            self._next_flush = now + 1.0
            if self.log is not None:
                self.log.flush()
                self.log.write_summary(self.summary())
        self.linkset.refresh_signing()

    def request_stop(self, *_args: Any) -> None:
        self.stopping = True

    def run(self, duration_s: float | None = None) -> None:
        """Serve until SIGTERM/SIGINT (or ``duration_s`` wall seconds). In lockstep, serve the
        station's grants until it is gone, then go on on the wall clock."""
        signal.signal(signal.SIGTERM, self.request_stop)
        signal.signal(signal.SIGINT, self.request_stop)
        socks = {link.sock: link for link in self.links}
        t_end = None if duration_s is None else time.monotonic() + duration_s
        try:
            if self.lockstep:
                self._run_lockstep(socks, t_end)
            self.clock.start(self.vehicle.t)
            while not self.stopping:
                self.sync_physics()
                self._release_delayed()
                self.send_statustexts()
                self.send_due_telemetry()
                self.commands.missions.tick(self.vehicle.t)
                # the next stretch of simulated time (this iteration's input, the next one's
                # physics) starts at the time just reported: no two telemetry points are more
                # than one tick's bound apart
                self.clock.begin_tick(self.vehicle.t)
                self._housekeeping()
                if t_end is not None and time.monotonic() >= t_end:
                    break
                try:
                    ready, _, _ = select.select(list(socks), [], [], self.next_wakeup_wall())
                except InterruptedError:
                    continue
                for sock in ready:
                    self._receive(socks[sock])
        finally:
            self.close()

    def _receive(self, link: Link) -> None:
        """Read and handle what is waiting on ``link`` (at most 256 datagrams)."""
        for _ in range(256):
            try:
                data, addr = link.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                if self.lockstep and link is self.ls_master:
                    self._station_gone()
                    break
                self.count("recv_errors")
                break
            except OSError:
                self.count("recv_errors")
                break
            self.on_datagram(link, data, addr)

    # ------------------------------------------------------------------ lockstep
    def _run_lockstep(self, socks: dict[Any, Link], t_end: float | None) -> None:
        """The lockstep loop: nothing moves but on a grant (:meth:`lockstep_grant`, called
        from the datagram handler). Before the first grant, HEARTBEAT + advertisement every
        ADVERT_PERIOD_WALL_S on each link no GCS has spoken on (a UDP peer learns where to
        send from them); halted, watch for a silent or vanished station."""
        while not self.stopping and self.lockstep:
            self._housekeeping()
            if t_end is not None and time.monotonic() >= t_end:
                self.stopping = True
                break
            self._lockstep_watch()
            try:
                ready, _, _ = select.select(list(socks), [], [], LS.PROBE_WALL_S / 4)
            except InterruptedError:
                continue
            for sock in ready:
                self._receive(socks[sock])

    def _advertise(self, link: Link) -> None:
        """HEARTBEAT and the lockstep advertisement on ``link`` (before the first grant)."""
        hb = self.telemetry.build(link.mav, mavlink.MAVLINK_MSG_ID_HEARTBEAT)
        if hb is not None:
            self._emit_now(link, hb)
        self._emit_now(link, link.mav.named_value_int_encode(
            int(round(self.vehicle.t * 1000.0)), LS.REPLY_NAME.encode(), LS.ADVERT_VALUE))

    def _emit_now(self, link: Link, msg: Any) -> None:
        """Send ``msg`` now, past --loss and --latency-ms (the lockstep clock channel)."""
        try:
            buf = msg.pack(link.mav)
        except Exception as exc:
            self._report_error(f"pack {msg.get_type()}: {exc}")
            return
        self.linkset.emit_now(link, buf, self.now_sim())

    def on_gcs_heartbeat(self, link: Link) -> None:
        """A GCS HEARTBEAT: before the first grant, a lockstep mock answers it with its own
        HEARTBEAT and the advertisement (the station learns it may grant)."""
        if self.lockstep and self.ls_master is None:
            self._ls_heard.add(link.index)
            self._advertise(link)

    def lockstep_grant(self, link: Link, m: Any) -> None:
        """A grant (NAMED_VALUE_INT ``LOCKSTEP``/``LOCKSTEP_P``, :mod:`sitl_mock.lockstep`):
        advance the world as it allows, then reply."""
        if not self.lockstep:
            self.count("lockstep_grant_ignored")
            if self.stats["lockstep_grant_ignored"] == 1:
                text = "Lockstep tick ignored: this vehicle runs on the wall clock"
                self.vehicle.say(V.SEV_WARNING, text)
                print(f"sitl-mock: {text} (start sitl-mock --lockstep)", file=sys.stderr,
                      flush=True)
            return
        if self.ls_master is None:
            self.ls_master = link
            LS.watch_port(link.sock)
        elif link is not self.ls_master:
            self.count("lockstep_grant_other_link")
            return
        kind = LS.grant_name(m)
        grant = LS.Grant(int(m.time_boot_ms), float(m.value) / 1000.0,
                         kind == LS.STATE_GRANT_NAME)
        self.ls_grants += 1
        self.linkset.begin_batch()
        try:
            if grant.until_s > self.vehicle.t + 1e-9 or self.ls_grants == 1:
                self._advance(grant)
            self.send_statustexts()
            self._emit_now(link, link.mav.named_value_int_encode(
                int(round(self.vehicle.t * 1000.0)), LS.REPLY_NAME.encode(), grant.seq))
        finally:
            self.linkset.flush()
        self.ls_halt_wall = time.monotonic()
        self.ls_noticed = False

    def _advance(self, grant: LS.Grant) -> None:
        """Physics steps up to the grant (see :mod:`sitl_mock.lockstep`), each followed by
        what is due then: delayed datagrams, STATUSTEXTs, telemetry."""
        v = self.vehicle
        limit = grant.until_s + (LS.STATE_GRANT_BOUND_S if grant.on_state else 0.0)
        self._emit_due()
        while not (grant.on_state and self._lpn_sent_t >= grant.until_s - 1e-9):
            if v.t >= limit - 1e-9:  # at the first physics step at or after the limit
                break
            self._physics_step()
            self._emit_due()

    def _emit_due(self) -> None:
        self._release_delayed()
        self.commands.missions.tick(self.vehicle.t)
        self.send_statustexts()
        self.send_due_telemetry()

    def _lockstep_watch(self) -> None:
        """Halted: say once when no grant came for HALT_NOTICE_WALL_S; probe the station's
        port every PROBE_WALL_S (an empty datagram; a closed port comes back as an error)."""
        master = self.ls_master
        now = time.monotonic()
        if master is None:  # not started: advertise where no GCS has spoken yet
            if now - self._ls_probe_wall > LS.ADVERT_PERIOD_WALL_S:
                self._ls_probe_wall = now
                for link in self.links:
                    if link.index not in self._ls_heard:
                        self._advertise(link)
            return
        halted = now - self.ls_halt_wall
        if halted > LS.HALT_NOTICE_WALL_S and not self.ls_noticed:
            self.ls_noticed = True
            text = (f"{LS.NOTICE_PREFIX}no tick for {halted:.0f} s; world held at "
                    f"t={self.vehicle.t:.2f}")
            self.vehicle.say(V.SEV_WARNING, text)
            self.send_statustexts()
            print(f"sitl-mock: {text}", file=sys.stderr, flush=True)
        if halted > LS.PROBE_WALL_S and now - self._ls_probe_wall > LS.PROBE_WALL_S:
            self._ls_probe_wall = now
            with contextlib.suppress(OSError):
                master.sock.sendto(b"", master.target)

    def _station_gone(self) -> None:
        """The master's port is closed: lockstep ends, the wall clock takes over (failsafes
        then fire in vehicle time)."""
        self.lockstep = False
        self._ls_gone_t = round(float(self.vehicle.t), 3)
        text = f"{LS.NOTICE_PREFIX}station gone at t={self.vehicle.t:.2f}; wall clock now"
        self.count("lockstep_station_gone")
        self.vehicle.say(V.SEV_WARNING, text)
        self.send_statustexts()
        print(f"sitl-mock: {text}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.log is not None and not self.log.closed:
            self.log.write_summary(self.summary())
            self.log.close()
        self.linkset.close()
