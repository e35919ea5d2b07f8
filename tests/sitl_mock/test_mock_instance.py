"""sitl-mock --instance I (PX4 SITL's multi-vehicle convention) and --home-offset, checked
over real loopback UDP with pymavlink: system id I+1, PX4's ports for instance I, and the
geodetic home moved by the offset while LOCAL_POSITION_NED stays relative to that home."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavextra
from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.cli import instance_ports
from sitl_mock.testing import MavClient, running_mock

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
HOME = (47.397742, 8.545594, 488.0)  # the mock's default --home (PX4 SITL's)


def test_instance_ports_follow_px4_rc_mavlink() -> None:
    # ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink: offboard 14580+i -> 14540+i (14549
    # above 9), GCS 18570+i -> 14550
    assert instance_ports(0) == ([("127.0.0.1", 14540), ("127.0.0.1", 14550)], [14580, 18570])
    assert instance_ports(3) == ([("127.0.0.1", 14543), ("127.0.0.1", 14550)], [14583, 18573])
    assert instance_ports(12)[0][0] == ("127.0.0.1", 14549)


def _bind_or_skip(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
    except OSError:
        s.close()
        pytest.skip(f"UDP port {port} is in use on this machine")
    s.settimeout(0.2)
    return s


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _recv_until(sock: socket.socket, parser, want: str, timeout: float, cond=None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            data, addr = sock.recvfrom(65535)
        except TimeoutError:
            continue
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == want and (cond is None or cond(m)):
                return m, addr
    raise AssertionError(f"no {want} within {timeout} s")


def test_instance_uses_px4_ports_and_sysid() -> None:
    inst = 7
    outs, (api_local, gcs_local) = instance_ports(inst)
    api_remote = outs[0][1]
    for p in (api_local, gcs_local):
        if not _port_free(p):
            pytest.skip(f"UDP port {p} is in use on this machine")
    api = _bind_or_skip(api_remote)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl_mock", "--instance", str(inst), "--duration", "60"],
        env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.2)
    try:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        hb, addr = _recv_until(api, parser, "HEARTBEAT", 15.0)
        assert hb.get_srcSystem() == inst + 1
        assert addr == ("127.0.0.1", api_local)  # sent from its offboard port 14580+i
        # the GCS link listens on 18570+i and answers whoever talks to it
        me = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        gcs.sendto(me.heartbeat_encode(6, 8, 0, 0, 4).pack(me), ("127.0.0.1", gcs_local))
        gparser = mavlink.MAVLink(None)
        gparser.robust_parsing = True
        hb2, addr2 = _recv_until(gcs, gparser, "HEARTBEAT", 10.0)
        assert hb2.get_srcSystem() == inst + 1 and addr2 == ("127.0.0.1", gcs_local)
        # commands addressed to instance 0's system id are not for it
        req = me.command_long_encode(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)
        gcs.sendto(req.pack(me), ("127.0.0.1", gcs_local))
        req = me.command_long_encode(inst + 1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)
        gcs.sendto(req.pack(me), ("127.0.0.1", gcs_local))
        ack, _ = _recv_until(gcs, gparser, "COMMAND_ACK", 5.0, lambda m: m.command == 512)
        assert ack.result == 0 and ack.get_srcSystem() == inst + 1
    finally:
        proc.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(5)
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        api.close()
        gcs.close()


def _home_and_fix(c: MavClient, sysid: int) -> tuple[object, object, object]:
    c.wait_heartbeat(10)
    c.send_heartbeat()
    ack = c.command(512, 242, target_system=sysid)  # REQUEST_MESSAGE HOME_POSITION
    assert ack.result == 0
    home = c.wait("HOME_POSITION", timeout=5)
    fix = c.wait("GLOBAL_POSITION_INT", timeout=5)
    lpn = c.wait("LOCAL_POSITION_NED", timeout=5)
    return home, fix, lpn


def test_a_fleet_of_two_reports_its_own_homes() -> None:
    # two instances 6 m apart east-west and 2 m north; each reports LOCAL_POSITION_NED from its
    # own home (parked: ~0) and a global position at fleet origin + its offset
    offsets = {0: (-3.0, 0.0, 0.0), 1: (3.0, 2.0, 0.0)}
    with contextlib.ExitStack() as stack:
        mocks = {
            i: stack.enter_context(
                running_mock(instance=i, home_offset=",".join(str(v) for v in off), speed=2)
            )
            for i, off in offsets.items()
        }
        for i, mock in mocks.items():
            assert mock.sysid == i + 1
            c = stack.enter_context(MavClient(mock.gcs_url, target_system=i + 1))
            home, fix, lpn = _home_and_fix(c, i + 1)
            assert home.get_srcSystem() == i + 1
            east, north, _ = offsets[i]
            lat, lon = mavextra.gps_offset(HOME[0], HOME[1], east, north)
            assert home.latitude == pytest.approx(lat * 1e7, abs=2)  # 1e-7 deg ~ 1 cm
            assert home.longitude == pytest.approx(lon * 1e7, abs=2)
            assert fix.lat == pytest.approx(lat * 1e7, abs=2)
            assert fix.lon == pytest.approx(lon * 1e7, abs=2)
            assert abs(lpn.x) < 0.05 and abs(lpn.y) < 0.05  # relative to its own home
            got = mavextra.distance_lat_lon(HOME[0], HOME[1], fix.lat * 1e-7, fix.lon * 1e-7)
            assert got == pytest.approx((east**2 + north**2) ** 0.5, abs=0.02)


def test_bad_instance_and_offset_are_refused() -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for args, text in (
        (["--instance", "-1"], "--instance: must be 0..249"),
        (["--home-offset", "1,2"], "--home-offset: expected 3 comma-separated numbers"),
    ):
        res = subprocess.run(
            [sys.executable, "-m", "sitl_mock", *args], env=env, capture_output=True,
            text=True, timeout=60,
        )
        assert res.returncode == 2 and text in res.stderr, res.stderr
