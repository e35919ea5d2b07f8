"""``sitl-mock`` command line (argparse): options -> :class:`sitl_mock.server.MockConfig`."""

from __future__ import annotations

import argparse
import ipaddress
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from controller.model import QuadModel
from mavcommon.signing import SigningKeyError, load_signing_key

from .ardupilot import ArduPilotDialect
from .mission_vehicle import VehicleFileError, read_mission_vehicle
from .plant import PLANT_NAMES, PlantError, resolve_plant
from .px4 import Dialect, Px4Dialect
from .server import LinkSpec, MockConfig, MockServer
from .telemetry import EARTH_RADIUS_M

DEFAULT_OUTS = [("127.0.0.1", 14540), ("127.0.0.1", 14550)]
DEFAULT_LISTEN = [14580, 18570]


class CliError(ValueError):
    """A command-line value is invalid (the message names the option)."""


def _floats(text: str, n: int | None, option: str) -> list[float]:
    try:
        vals = [float(s) for s in text.split(",")]
    except ValueError:
        raise CliError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if n is not None and len(vals) != n:
        raise CliError(f"{option}: expected {n} comma-separated numbers, got {len(vals)}")
    if not all(math.isfinite(v) for v in vals):
        raise CliError(f"{option}: values must be finite, got {text!r}")
    return vals


def parse_out(text: str) -> tuple[str, int]:
    """``udp:HOST:PORT`` (or ``HOST:PORT``) -> (host, port)."""
    body = text[4:] if text.startswith(("udp:", "udpout:")) else text
    body = body.split(":", 1)[1] if text.startswith("udpout:") else body
    host, sep, port_s = body.rpartition(":")
    if not sep or not host:
        raise CliError(f"--out: expected udp:HOST:PORT, got {text!r}")
    try:
        port = int(port_s)
        ipaddress.ip_address(host)
    except ValueError:
        raise CliError(f"--out: expected udp:IPv4:PORT with a numeric IP, got {text!r}") from None
    if not 1 <= port <= 65535:
        raise CliError(f"--out: port must be 1..65535, got {port}")
    return host, port


def parse_listen(text: str, bind: str) -> tuple[str, int]:
    """``PORT`` or ``HOST:PORT`` -> (host, port); 0 = any free port."""
    host, sep, port_s = text.rpartition(":")
    host = host if sep else bind
    try:
        port = int(port_s)
        ipaddress.ip_address(host)
    except ValueError:
        raise CliError(f"--listen: expected PORT or IP:PORT, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise CliError(f"--listen: port must be 0..65535, got {port}")
    return host, port


class OneLineParser(argparse.ArgumentParser):
    """argparse with one-line errors: ``sitl-mock: error: WHAT (see sitl-mock --help)`` on
    stderr, exit 2 (no usage block in front of it)."""

    def error(self, message: str) -> Any:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser(
    parser_class: type[argparse.ArgumentParser] = OneLineParser,
) -> argparse.ArgumentParser:
    """The option parser; ``parser_class`` decides what a bad option does (default: one line
    on stderr, exit 2)."""
    p = parser_class(
        prog="sitl-mock",
        description="PX4-like (or, with --autopilot ardupilot, ArduCopter-like) MAVLink 2 "
        "quadrotor over UDP, flying the paper's model "
        "(controller.model). Link i listens on --listen[i] and sends to --out[i] until "
        "someone talks to it, then replies to the last sender. Link 0 is the API/offboard "
        "link (fast telemetry), others are GCS links.",
    )
    p.add_argument("--out", action="append", metavar="udp:HOST:PORT",
                   help="where link i sends (repeatable; default udp:127.0.0.1:14540 and "
                   "udp:127.0.0.1:14550)")
    p.add_argument("--listen", action="append", metavar="[IP:]PORT",
                   help="port link i binds (repeatable; default 14580, 18570; 0 = free port)")
    p.add_argument("--ready-file", dest="ready_file", type=Path, metavar="PATH",
                   help="once the links are bound, before the first frame is sent, write "
                   "their ports to PATH as JSON (written whole or not at all)")
    p.add_argument("--bind", default="127.0.0.1",
                   help="address the links bind to (default 127.0.0.1; 0.0.0.0 only if asked)")
    p.add_argument("--sysid", type=int, default=None,
                   help="MAVLink system id (default 1, or instance + 1)")
    p.add_argument("--instance", type=int, default=0, metavar="I",
                   help="PX4 SITL multi-vehicle instance (as px4 -i I): sysid I+1, API link "
                   "listens on 14580+I and sends to 14540+I (14549 from I = 10), GCS link "
                   "listens on 18570+I and sends to 14550; explicit --sysid/--out/--listen win")
    p.add_argument("--home-offset", default="0,0,0", metavar="E,N,U",
                   help="this vehicle's home, ENU m from --home (a fleet's shared origin): "
                   "GLOBAL_POSITION_INT/HOME_POSITION move, LOCAL_POSITION_NED stays from home")
    p.add_argument("--speed", type=float, default=1.0,
                   help="simulated seconds per wall second (default 1 = real time)")
    p.add_argument("--mission", type=Path, help="mission TOML; its [vehicle] table sets the model")
    p.add_argument("--tau", help="4 time constants fwd,left,up,yaw (s); overrides the mission")
    p.add_argument("--gain", help="4 steady-state gains (-); overrides the mission")
    p.add_argument("--u-max", dest="u_max", help="u_max: 1 or 4 values (m/s, m/s, m/s, rad/s)")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing: passphrase file (key = SHA-256 of line 1)")
    p.add_argument("--log", type=Path, metavar="DIR", help="write state.csv, setpoints.csv, "
                   "traffic.tlog and summary.json to DIR")
    p.add_argument("--loss", type=float, default=0.0,
                   help="drop this fraction of incoming and outgoing datagrams (0..1)")
    p.add_argument("--latency-ms", type=float, default=0.0,
                   help="delay every datagram in each direction by this (simulated ms)")
    p.add_argument("--blackout", action="append", default=[], metavar="T0:DURATION",
                   help="drop every datagram both ways from simulated time T0 (s) for "
                   "DURATION s (a link that goes away; repeatable)")
    p.add_argument("--wind", default="0,0,0", metavar="VX,VY,VZ",
                   help="steady wind, ENU m/s: velocity disturbance on the plant")
    p.add_argument("--gust", type=float, default=0.0, metavar="M/S",
                   help="gust sigma (m/s, per ENU axis; 2 s correlation time)")
    p.add_argument("--mismatch", type=float, default=0.0, metavar="FRACTION",
                   help="true plant S, F = nominal * (1 + FRACTION)")
    p.add_argument("--noise", type=float, default=0.0, metavar="SIGMA",
                   help="Gaussian noise on reported position (m) and velocity (m/s)")
    p.add_argument("--seed", type=int, help="random seed (noise, loss, gusts; lockstep: 0 "
                   "when not given)")
    p.add_argument("--lockstep", action="store_true",
                   help="the world advances only on the station's grants (gcs --lockstep; "
                   "docs/lockstep.md); --speed then only applies if the station goes away")
    p.add_argument("--home", default="47.397742,8.545594,488.0", metavar="LAT,LON,ALT",
                   help="home (deg, deg, m AMSL); default PX4 SITL's")
    p.add_argument("--heading", type=float, default=90.0, metavar="DEG",
                   help="initial compass heading (NED yaw, deg; default 90 = east = ENU yaw 0)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter at start-up (repeatable)")
    p.add_argument("--duration", type=float, help="exit after this many wall seconds")
    p.add_argument("--plant", default="model", metavar="NAME|FILE.toml",
                   help=f"the true plant: {', '.join(PLANT_NAMES)} or a TOML file of plant "
                   "parameters (default model = the paper's first-order model)")
    p.add_argument("--plant-param", action="append", default=[], metavar="KEY=VALUE",
                   help="override a velocity-loop plant parameter, e.g. delay=0.1 or wn_x=4 "
                   "(repeatable; comma-separated pairs allowed)")
    p.add_argument("--autopilot", choices=AUTOPILOTS, default="px4",
                   help="autopilot dialect on the wire: px4 (default) or ardupilot "
                   "(ArduCopter: GUIDED, Copter mode numbers, ArduPilot parameters)")
    p.add_argument("--battery-swap", dest="battery_swap", action="store_true",
                   help="a full battery at every disarm, as an operator swaps it between "
                   "flights (gcs soak flies hours of missions on one mock)")
    p.add_argument("--carry-home", dest="carry_home", action="store_true",
                   help="back on home, at rest, at every disarm on the ground, as an operator "
                   "carries it to its pad between flights (gcs soak)")
    p.add_argument("--prearm-s", dest="prearm_s", type=float, default=None, metavar="S",
                   help="ardupilot: simulated s after start until the EKF has GPS (no "
                   "LOCAL_POSITION_NED, arming refused before; default 3, a real SITL ~30)")
    return p


def instance_ports(instance: int) -> tuple[list[tuple[str, int]], list[int]]:
    """PX4 SITL's ports for ``px4 -i instance`` (ROMFS init.d-posix/px4-rc.mavlink): the
    offboard/API link sends to 14540+i (14549 for i > 9) from local 14580+i, the GCS link
    sends to 14550 (every instance: QGroundControl tells them apart by system id) from local
    18570+i. Returns (outs, listen ports), link 0 first."""
    api_remote = 14540 + instance if instance <= 9 else 14549
    return [("127.0.0.1", api_remote), ("127.0.0.1", 14550)], [14580 + instance, 18570 + instance]


def offset_home(
    home: tuple[float, float, float], enu: tuple[float, float, float]
) -> tuple[float, float, float]:
    """Geodetic home moved by ``enu`` (m east, north, up), with the same flat-earth
    conversion the telemetry uses for GLOBAL_POSITION_INT (exact at the metre scale of a
    fleet)."""
    lat0, lon0, alt0 = home
    lat = lat0 + math.degrees(enu[1] / EARTH_RADIUS_M)
    lon = lon0 + math.degrees(enu[0] / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
    return lat, lon, alt0 + enu[2]
AUTOPILOTS = ("px4", "ardupilot")
#: Default --prearm-s (simulated s): short so tests stay fast.
DEFAULT_PREARM_S = 3.0


def dialect_from_args(ns: argparse.Namespace) -> Dialect:
    """The autopilot dialect the options ask for; raises CliError naming the bad option."""
    if ns.autopilot == "px4":
        if ns.prearm_s is not None:
            raise CliError("--prearm-s: only with --autopilot ardupilot")
        return Px4Dialect()
    prearm = DEFAULT_PREARM_S if ns.prearm_s is None else float(ns.prearm_s)
    if not (math.isfinite(prearm) and 0 <= prearm <= 3600):
        raise CliError(f"--prearm-s: must be 0..3600 simulated s, got {ns.prearm_s}")
    return ArduPilotDialect(prearm_s=prearm)


def config_from_args(ns: argparse.Namespace) -> MockConfig:
    """Validate parsed options; raises CliError naming the bad option."""
    if not 0 <= ns.instance <= 249:
        raise CliError(f"--instance: must be 0..249, got {ns.instance}")
    links = _links(ns)
    sysid = ns.instance + 1 if ns.sysid is None else ns.sysid
    if not 1 <= sysid <= 250:
        raise CliError(f"--sysid: must be 1..250, got {sysid}")
    if not (math.isfinite(ns.speed) and 0.01 <= ns.speed <= 1000):
        raise CliError(f"--speed: must be in 0.01..1000, got {ns.speed}")
    _check_faults(ns)
    blackouts = [_blackout(b) for b in ns.blackout]
    wind = _floats(ns.wind, 3, "--wind")
    home = _home(ns)
    heading = float(ns.heading)
    if not math.isfinite(heading):
        raise CliError(f"--heading: must be finite degrees, got {ns.heading}")
    model, extra = _model(ns)
    key = None
    if ns.signing_key is not None:
        try:
            key = load_signing_key(ns.signing_key)
        except SigningKeyError as exc:
            raise CliError(f"--signing-key: {exc}") from None
    try:
        plant = resolve_plant(ns.plant, ns.plant_param)
    except PlantError as exc:
        raise CliError(str(exc)) from None
    if plant is not None and ns.mismatch:
        raise CliError("--mismatch: applies to --plant model only")
    return MockConfig(
        plant=plant, links=links, sysid=sysid, speed=ns.speed, model=model,
        takeoff_alt=extra.get("takeoff_altitude"), takeoff_speed=extra.get("takeoff_speed"),
        land_speed=extra.get("land_speed"), signing_key=key, log_dir=ns.log, loss=ns.loss,
        latency_ms=ns.latency_ms, blackouts=tuple(blackouts),
        wind_enu=(wind[0], wind[1], wind[2]), gust=ns.gust,
        mismatch=ns.mismatch, noise=ns.noise, seed=ns.seed, lockstep=bool(ns.lockstep),
        home=home, params=_params(ns.param), heading_deg=heading,
        battery_swap=bool(ns.battery_swap), carry_home=bool(ns.carry_home),
    )


def _links(ns: argparse.Namespace) -> list[LinkSpec]:
    """``--out``/``--listen``/``--bind`` (or the ``--instance``'s ports) as link specs: the
    first the API link, the rest GCS links."""
    inst_outs, inst_listen = instance_ports(ns.instance)
    outs = [parse_out(o) for o in ns.out] if ns.out else inst_outs
    listens = [parse_listen(s, ns.bind) for s in ns.listen] if ns.listen else []
    try:
        ipaddress.ip_address(ns.bind)
    except ValueError:
        raise CliError(f"--bind: not an IP address: {ns.bind!r}") from None
    links = []
    for i, (host, port) in enumerate(outs):
        if i < len(listens):
            lhost, lport = listens[i]
        else:
            lhost, lport = ns.bind, inst_listen[i] if i < len(inst_listen) else 0
        links.append(LinkSpec(lhost, lport, host, port, "api" if i == 0 else "gcs"))
    if len(listens) > len(outs):
        raise CliError(f"--listen given {len(listens)} times but only {len(outs)} --out links")
    return links


def _check_faults(ns: argparse.Namespace) -> None:
    """The link and world faults' ranges: --loss, --latency-ms, --gust, --mismatch, --noise."""
    if not 0.0 <= ns.loss < 1.0:
        raise CliError(f"--loss: must be a fraction in [0, 1), got {ns.loss}")
    if not (math.isfinite(ns.latency_ms) and 0 <= ns.latency_ms <= 10000):
        raise CliError(f"--latency-ms: must be 0..10000, got {ns.latency_ms}")
    if not (math.isfinite(ns.gust) and ns.gust >= 0):
        raise CliError(f"--gust: must be >= 0 m/s, got {ns.gust}")
    if not (math.isfinite(ns.mismatch) and -0.9 <= ns.mismatch <= 10):
        raise CliError(f"--mismatch: must be in [-0.9, 10], got {ns.mismatch}")
    if not (math.isfinite(ns.noise) and ns.noise >= 0):
        raise CliError(f"--noise: must be >= 0, got {ns.noise}")


def _home(ns: argparse.Namespace) -> tuple[float, float, float]:
    """``--home`` (deg, deg, m AMSL) moved by ``--home-offset`` (ENU m, at most 10 km)."""
    home = _floats(ns.home, 3, "--home")
    if not (-90 <= home[0] <= 90 and -180 <= home[1] <= 180):
        raise CliError(f"--home: latitude/longitude out of range: {ns.home}")
    off = _floats(ns.home_offset, 3, "--home-offset")
    if max(abs(v) for v in off) > 10000.0:
        raise CliError(f"--home-offset: more than 10 km from --home: {ns.home_offset}")
    lat, lon, alt = offset_home((home[0], home[1], home[2]), (off[0], off[1], off[2]))
    return (lat, lon, alt)


def _model(ns: argparse.Namespace) -> tuple[QuadModel, dict[str, float]]:
    """The plant's model: the ``--mission`` file's ``[vehicle]`` (with its take-off and landing
    figures in the dict), then ``--tau``/``--gain``/``--u-max`` over it."""
    model = QuadModel()
    extra: dict[str, float] = {}
    if ns.mission is not None:
        try:
            mv = read_mission_vehicle(ns.mission)
        except VehicleFileError as exc:
            raise CliError(f"--mission: {exc}") from None
        model = mv.model
        extra = {"takeoff_altitude": mv.takeoff_altitude, "takeoff_speed": mv.takeoff_speed,
                 "land_speed": mv.land_speed}
    if ns.tau or ns.gain or ns.u_max:
        tau = _floats(ns.tau, 4, "--tau") if ns.tau else [-1 / s for s in model.S.diagonal()]
        gain = (_floats(ns.gain, 4, "--gain") if ns.gain
                else list(model.F.diagonal() * tau))
        u_max: list[float] | float = list(model.u_max)
        if ns.u_max:
            vals = _floats(ns.u_max, None, "--u-max")
            if len(vals) not in (1, 4):
                raise CliError("--u-max: give 1 or 4 values")
            u_max = vals[0] if len(vals) == 1 else vals
        try:
            model = QuadModel.from_time_constants(tau, gain, u_max)
        except ValueError as exc:
            raise CliError(f"--tau/--gain/--u-max: {exc}") from None
    return model, extra


def _params(items: list[str]) -> dict[str, float]:
    """``--param NAME=VALUE`` items as a table (values as floats)."""
    params: dict[str, float] = {}
    for item in items:
        name, sep, val = item.partition("=")
        if not sep:
            raise CliError(f"--param: expected NAME=VALUE, got {item!r}")
        try:
            params[name.strip()] = float(val)
        except ValueError:
            raise CliError(f"--param: {name}: not a number: {val!r}") from None
    return params


def _blackout(text: str) -> tuple[float, float]:
    """``T0:DURATION`` (simulated s) -> (start, end); CliError naming the option."""
    t0, sep, dur = text.partition(":")
    try:
        a, d = float(t0), float(dur)
    except ValueError:
        a = d = math.nan
    if not sep or not (math.isfinite(a) and math.isfinite(d) and a >= 0 and 0 < d <= 3600):
        raise CliError(f"--blackout: want T0:DURATION (s, T0 >= 0, 0 < DURATION <= 3600), "
                       f"got {text!r}")
    return a, a + d


def write_ready_file(path: Path, server: MockServer, sysid: int) -> None:
    """Write ``{"pid", "sysid", "links": [{"kind", "listen": [HOST, PORT], "out": [HOST,
    PORT]}, ...]}`` (link 0 first; ``listen`` the port each link's socket is bound to, the
    kernel's choice for ``--listen 0``) to ``path``, through a temporary file renamed over it,
    so a reader sees the whole file or none. Called before the server sends anything: whoever
    received a frame from it finds the file there."""
    doc = {
        "pid": os.getpid(),
        "sysid": sysid,
        "links": [
            {"kind": link.spec.kind, "listen": [link.spec.listen_host, link.local_port],
             "out": [link.target[0], link.target[1]]}
            for link in server.links
        ],
    }
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point; returns the exit status."""
    parser = build_parser()
    ns = parser.parse_args(argv)
    try:
        cfg = config_from_args(ns)
        server = MockServer(cfg, dialect_from_args(ns))
    except CliError as exc:
        parser.error(str(exc))
    except ValueError as exc:  # e.g. a --param out of range / unknown
        parser.error(str(exc))
    except OSError as exc:
        print(f"sitl-mock: cannot open link sockets: {exc}", file=sys.stderr)
        return 2
    ports = ", ".join(
        f"{link.spec.kind} {link.spec.listen_host}:{link.local_port}->"
        f"{link.target[0]}:{link.target[1]}" for link in server.links
    )
    if ns.ready_file is not None:
        try:
            write_ready_file(ns.ready_file, server, cfg.sysid)
        except OSError as exc:
            print(f"sitl-mock: cannot write --ready-file: {exc}", file=sys.stderr)
            server.close()
            return 2
    extra = "" if server.dialect.name == "px4" else f", autopilot {server.dialect.name}"
    print(f"sitl-mock: sysid {cfg.sysid}, speed {cfg.speed:g}x, links: {ports}{extra}",
          file=sys.stderr, flush=True)
    server.run(duration_s=ns.duration)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
